"""``ares perform``: send one perform request to the controller, print the reply and, with
``--wait``, the event that ends the movement (finished or preempted). Output is one JSON object
per line on stdout. Exit code 0 accepted (and finished with ``--wait``), 1 rejected or preempted,
2 no reply / timeout (with one plain line on stderr saying what was reached and what to start).

Run: ``ares perform jab --target 0.56 0.15 1.47 --duration 0.4 --wait``
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from shared import keys
from shared.bus import BusError, isolation, open_session, reached
from shared.codec import CodecError, decode_message, encode_message
from shared.config import BusConfig, ConfigError, load_config
from shared.messages import ControllerEvent, PerformReply, PerformRequest

RETRY_S = 0.05


@dataclass
class PerformConfig(BusConfig):
    """Ask the controller to perform a primitive."""

    primitive: str = field(default="", metadata={"help": "primitive name: jab, hook, elbow, shield, uppercut",
                                                 "positional": True})
    target: list[float] = field(default_factory=list, metadata={"help": "effector target X Y Z (m, world frame)"})
    params: list[float] = field(default_factory=list, metadata={"help": "mixing parameters (adverb values)"})
    duration: float | None = field(default=None, metadata={"help": "duration in s (default: from the exemplars)"})
    id: str | None = field(default=None, metadata={"help": "request id (default: the controller picks one)"})
    robot: str = field(default="ares", metadata={"help": "robot id in robot/{robot}/perform"})
    wait: bool = field(default=False, metadata={"help": "wait for the movement to finish and print that event"})
    timeout_s: float = field(default=10.0, metadata={"help": "how long to wait for the reply and, with --wait, the end"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.primitive:
            raise ConfigError("give a primitive name, e.g. ares perform jab")
        if self.target and len(self.target) != 3:
            raise ConfigError(f"--target takes X Y Z (3 numbers), got {len(self.target)}")
        if self.target and self.params:
            raise ConfigError("give --target or --params, not both")
        if self.timeout_s <= 0:
            raise ConfigError("timeout_s must be > 0")


def request_of(cfg: PerformConfig) -> PerformRequest:
    return PerformRequest(primitive=cfg.primitive, target=cfg.target or None, params=cfg.params or None,
                          duration_s=cfg.duration, id=cfg.id)


def perform(session, robot: str, request: PerformRequest | bytes, timeout_s: float = 10.0) -> PerformReply | None:
    """Send one request and return the controller's reply (None if nobody answered in time)."""
    payload = request if isinstance(request, bytes) else encode_message(request)
    deadline = time.monotonic() + timeout_s
    while True:
        # A session that has just connected may not know the controller's queryable yet: the get
        # then ends at once with no reply (the request reached nobody), so it is safe to retry.
        for reply in session.get(keys.perform(robot), payload=payload, timeout=max(0.01, deadline - time.monotonic())):
            if reply.ok is not None:
                return decode_message(PerformReply, reply.ok.payload.to_bytes())
        if time.monotonic() + RETRY_S >= deadline:
            return None
        time.sleep(RETRY_S)


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(PerformConfig, argv, prog="ares perform")
    try:
        session = open_session(cfg)
    except BusError as exc:  # client mode and no router
        print(json.dumps({"error": "cannot open a Zenoh session", "reason": str(exc)}), flush=True)
        print(f"ares perform: {exc}", file=sys.stderr)
        return 2
    try:
        ended: dict[str, ControllerEvent] = {}
        arrived = threading.Condition()

        def on_event(sample) -> None:
            try:
                event = decode_message(ControllerEvent, sample.payload.to_bytes())
            except CodecError:
                return
            if event.kind in ("finished", "preempted"):
                with arrived:
                    ended[event.id] = event
                    arrived.notify_all()

        sub = session.declare_subscriber(keys.events(cfg.robot), on_event) if cfg.wait else None
        reply = perform(session, cfg.robot, request_of(cfg), cfg.timeout_s)
        if reply is None:
            return _timed_out(session, cfg, f"no reply on {keys.perform(cfg.robot)} within {cfg.timeout_s:g} s",
                              "no controller answered: start `ares controller` (or `ares demo`)")
        print(reply.model_dump_json(exclude_none=True), flush=True)
        if not reply.accepted:
            return 1
        if not cfg.wait:
            return 0
        with arrived:
            if not arrived.wait_for(lambda: reply.id in ended, cfg.timeout_s):
                return _timed_out(session, cfg, f"{reply.id} did not finish within {cfg.timeout_s:g} s",
                                  f"no end event on {keys.events(cfg.robot)}: is the simulator running?")
            event = ended[reply.id]
        print(event.model_dump_json(exclude_none=True))
        if sub is not None:
            sub.undeclare()
        return 0 if event.kind == "finished" else 1
    finally:
        session.close()


def _timed_out(session, cfg: PerformConfig, what: str, if_reached: str) -> int:
    """Say plainly why nothing came: the bus is cut off (see shared.bus.isolation), or ``if_reached``."""
    why = isolation(session, cfg) or f"reached {', '.join(reached(session))} but {if_reached}"
    print(json.dumps({"error": what, "reason": why}), flush=True)
    print(f"ares perform: {what}: {why}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
