"""``ares router``: a Zenoh router in a Python process, for running the system without the
``eclipse/zenoh`` binary (the demo and tests use it; compose uses the official image).

Run: ``ares router`` (listens on ``tcp/127.0.0.1:7447``) · for services on other hosts:
``ares router --listen tcp/0.0.0.0:7447`` and connect them in client mode (docs/bus.md).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from shared.bus import open_session, zenoh_config
from shared.config import DEFAULT_ENDPOINT, BusConfig, endpoint, load_config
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


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(RouterConfig, argv, prog="ares router")
    setup_logging(cfg.log_level)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_session(cfg)
    listening = json.loads(zenoh_config(cfg).get_json("listen/endpoints"))
    log.info("router %s listening on %s", session.info.zid(), ", ".join(listening))
    try:
        stop.wait()
    finally:
        session.close()
    log.info("router stopped")
    return 0
