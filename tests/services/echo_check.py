"""Round trips through the echo service (tests/services/echo_service.py), run as a process, e.g. inside
a network namespace. Prints one JSON object; exits 0 when the echo came back, 1 when it did not.

    python -m tests.services.echo_check client [bus flags]   # ping a running echo service
    python -m tests.services.echo_check stack ENDPOINT LOGDIR # the demo's Stack: its router + an echo service
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from shared.bus import open_session, reached
from shared.config import BusConfig, load_config


def ping(session: zenoh.Session, timeout_s: float) -> bool:
    """Send "ping" to test/echo/in every 0.1 s until "PING" comes back on test/echo/out."""
    back = threading.Event()
    sub = session.declare_subscriber("test/echo/out", lambda s: s.payload.to_bytes() == b"PING" and back.set())
    pub = session.declare_publisher("test/echo/in")
    deadline = time.monotonic() + timeout_s
    while not back.is_set() and time.monotonic() < deadline:
        pub.put(b"ping")
        back.wait(0.1)
    pub.undeclare()
    sub.undeclare()
    return back.is_set()


@dataclass
class ClientConfig(BusConfig):
    timeout_s: float = field(default=5.0, metadata={"help": "how long to wait for the echo"})


def client(argv: list[str]) -> int:
    cfg = load_config(ClientConfig, argv, prog="echo_check client")
    session = open_session(cfg)
    try:
        echoed = ping(session, cfg.timeout_s)
        print(json.dumps({"echoed": echoed, "reached": reached(session)}), flush=True)
    finally:
        session.close()
    return 0 if echoed else 1


def stack(endpoint: str, log_dir: str) -> int:
    from shared.stack import Stack

    with Stack(endpoint, Path(log_dir)) as s:
        s.start("echo", instance="e1", module="tests.services.echo_service")
        s.wait_ready(timeout=30)
        echoed = ping(s.session, 10.0)
        result = {"echoed": echoed, "reached": reached(s.session)}
    result["exit_codes"] = s.exit_codes
    print(json.dumps(result), flush=True)
    return 0 if echoed and set(s.exit_codes.values()) == {0} else 1


if __name__ == "__main__":
    command, *rest = sys.argv[1:]
    sys.exit(client(rest) if command == "client" else stack(*rest))
