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
from shared.config import DEFAULT_ENDPOINT, BusConfig, load_config
from shared.service import setup_logging

log = logging.getLogger("ares.router")


@dataclass
class RouterConfig(BusConfig):
    mode: str = field(default="router", metadata={"help": "Zenoh mode (router)"})
    connect: list[str] = field(default_factory=list, metadata={"help": "other routers to connect to"})
    listen: list[str] | None = field(default=None, metadata={
        "help": f"endpoints to listen on (default {DEFAULT_ENDPOINT}: this host only; the --zenoh-config file's if it sets them)"})
    log_level: str = field(default="INFO", metadata={"help": "logging level"})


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
