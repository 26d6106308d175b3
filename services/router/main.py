"""``ares router``: a Zenoh router in a Python process, for running the system without the
``eclipse/zenoh`` binary (the demo and tests use it; compose uses the official image).

Run: ``ares router --listen tcp/127.0.0.1:7447``
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from shared.bus import open_session
from shared.config import DEFAULT_ENDPOINT, BusConfig, load_config
from shared.service import setup_logging

log = logging.getLogger("ares.router")


@dataclass
class RouterConfig(BusConfig):
    mode: str = field(default="router", metadata={"help": "Zenoh mode (router)"})
    connect: list[str] = field(default_factory=list, metadata={"help": "other routers to connect to"})
    listen: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT], metadata={"help": "endpoints to listen on"})
    log_level: str = field(default="INFO", metadata={"help": "logging level"})


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(RouterConfig, argv, prog="ares router")
    setup_logging(cfg.log_level)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_session(cfg)
    log.info("router listening on %s", ", ".join(cfg.listen))
    try:
        stop.wait()
    finally:
        session.close()
    log.info("router stopped")
    return 0
