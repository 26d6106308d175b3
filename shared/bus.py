"""Opening Zenoh sessions the same way in every program (flags as in zenoh-python's examples).

Default: peer mode, multicast scouting off, connecting to ``tcp/127.0.0.1:7447`` where the
demo's router (``ares router``) or the compose router listens. A peer keeps retrying its connect
endpoints in the background, so start order does not matter.

Usage::

    session = open_session(cfg)          # cfg: any BusConfig
    router = open_router("tcp/127.0.0.1:7447")   # e.g. in tests
"""

from __future__ import annotations

import json
import logging

import zenoh

from shared.config import BusConfig

log = logging.getLogger(__name__)
_logging_initialised = False


def zenoh_config(bus: BusConfig) -> zenoh.Config:
    conf = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    if bus.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    if bus.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(bus.multicast_scouting)))
    return conf


def open_session(bus: BusConfig) -> zenoh.Session:
    global _logging_initialised
    if not _logging_initialised:
        zenoh.init_log_from_env_or("error")
        _logging_initialised = True
    log.debug("opening Zenoh session mode=%s connect=%s listen=%s", bus.mode, bus.connect, bus.listen)
    return zenoh.open(zenoh_config(bus))


def open_router(*listen: str) -> zenoh.Session:
    """A Zenoh router inside this process, listening on the given endpoints (no connects)."""
    return open_session(BusConfig(mode="router", connect=[], listen=list(listen)))


def client_config(endpoint: str) -> BusConfig:
    """Bus settings for a program that talks through the router at ``endpoint``."""
    return BusConfig(mode="peer", connect=[endpoint], listen=[])
