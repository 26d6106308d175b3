"""``ares router``: a Zenoh router in a Python process, for running the system without the
``eclipse/zenoh`` binary (the demo and tests use it; compose uses the official image).

Run: ``ares router`` (listens on ``tcp/127.0.0.1:7447``) · for services on other hosts:
``ares router --listen tcp/0.0.0.0:7447`` and connect them in client mode (docs/bus.md) · a
deployment with users, passwords and an access-control list (docs/security.md):
``ares router --zenoh-config deploy/zenoh-router.json5 --users deploy/secrets/users.txt``.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from shared.bus import open_session, zenoh_config
from shared.config import DEFAULT_ENDPOINT, BusConfig, ConfigError, endpoint, load_config
from shared.credentials import CredentialsError, read_dictionary
from shared.service import setup_logging

log = logging.getLogger("ares.router")


@dataclass
class RouterConfig(BusConfig):
    """Run a Zenoh router: the meeting point every service connects to.

    By default it listens on tcp/127.0.0.1:7447, so only programs on this host reach it. To let
    services on other hosts join, listen on an address they can reach and start them in client
    mode (docs/bus.md, docs/deploy.md). In a deployment the eclipse/zenoh image plays this part
    (compose.yaml); this one runs in a Python process, with nothing to install.

    examples:
      ares router
      ares router --listen tcp/0.0.0.0:7447
      ares router --connect tcp/10.0.0.1:7447     # a second router on this host, joined to another
    """

    mode: str = field(default="router", metadata={"help": "Zenoh mode (a router)"})
    connect: list[str] = field(default_factory=list, metadata={"help": "other routers to connect to",
                                                               "metavar": "EP", "parse": endpoint})
    listen: list[str] | None = field(default=None, metadata={
        "help": f"endpoints to listen on (default {DEFAULT_ENDPOINT}: this host only; the --zenoh-config file's "
                "if it sets them)", "metavar": "EP", "parse": endpoint})
    log_level: str = field(default="INFO", metadata={"help": "logging level: DEBUG, INFO, WARNING or ERROR",
                                                     "metavar": "LEVEL"})
    users: str | None = field(default=None, metadata={
        "help": "file of the users this router authenticates, one user:password a line (overrides the "
                "--zenoh-config file's transport/auth/usrpwd/dictionary_file; make one with `ares credentials`)",
        "metavar": "FILE"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.users is not None:
            try:
                read_dictionary(self.users)
            except CredentialsError as exc:
                raise ConfigError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(RouterConfig, argv, prog="ares router")
    setup_logging(cfg.log_level)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = open_session(cfg, dictionary_file=cfg.users)
    except zenoh.ZError as exc:  # e.g. a config file naming a dictionary that is not there, a port in use
        print(f"ares router: cannot start: {exc}", file=sys.stderr)
        return 2
    conf = zenoh_config(cfg, dictionary_file=cfg.users)
    listening = json.loads(conf.get_json("listen/endpoints"))
    dictionary = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
    acl = json.loads(conf.get_json("access_control/enabled"))
    log.info("router %s listening on %s; authentication %s; access control %s", session.info.zid(),
             ", ".join(listening), f"on (users from {dictionary})" if dictionary else "off (anyone who reaches it joins)",
             "on" if acl else "off")
    try:
        stop.wait()
    finally:
        session.close()
    log.info("router stopped")
    return 0
