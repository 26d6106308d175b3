"""``ares perform``: send one perform request to the controller, print the reply and, with
``--wait``, the event that ends the movement (finished, preempted, aborted or expired). Output is
one JSON object per line on stdout. Exit code 0 accepted (and finished with ``--wait``), 1 rejected,
preempted, aborted or expired, 2 no reply / timeout (with one plain line on stderr saying what was
reached and what to start, or that the controller left the bus while the movement ran).

Run: ``ares perform jab --target 0.56 0.15 1.47 --duration 0.4 --wait``
"""

from __future__ import annotations

import json
import sys
import threading
import time

import zenoh
from collections.abc import Sequence
from dataclasses import dataclass, field

from shared import keys
from shared.bus import BusError, isolation, open_session, reached
from shared.codec import CodecError, decode_message
from shared.config import BusConfig, ConfigError, load_config
from shared.control.client import perform
from shared.credentials import program_credentials
from shared.messages import END_KINDS, ControllerEvent, PerformRequest


@dataclass
class PerformConfig(BusConfig):
    """Ask the controller to perform a primitive, and print its reply as one JSON line.

    Without --target or --params the controller performs the primitive's default variation; a
    target is where the primitive's effector should arrive (e.g. the left fist for the jab), in
    metres in the world frame (x forward, y to the robot's left, z up). With --wait it also prints
    the event that ends the movement. Exit code: 0 accepted (and finished, with --wait),
    1 rejected or preempted, 2 nobody answered (the reason is on stderr).

    examples:
      ares perform jab
      ares perform jab --target 0.56 0.15 1.47 --duration 0.4 --wait
      ares perform --target 0.56 0.15 1.47 jab
      ares perform hook --mode client --connect tcp/robot-host:7447
    """

    primitive: str = field(default="", metadata={"help": "primitive name: jab, hook, elbow, shield, uppercut",
                                                 "positional": True})
    target: list[float] = field(default_factory=list, metadata={
        "help": "effector target in m, world frame", "nargs": 3, "metavar": ("X", "Y", "Z")})
    params: list[float] = field(default_factory=list, metadata={
        "help": "mixing parameters (the primitive's adverb values) instead of a target", "nargs": "+",
        "metavar": "VALUE"})
    duration: float | None = field(default=None, metadata={"help": "duration in s (default: from the exemplars)",
                                                           "metavar": "S"})
    id: str | None = field(default=None, metadata={"help": "request id (default: the controller picks one)"})
    rest_s: float = field(default=0.0, metadata={"help": "hold the guard this long (sim s) before starting",
                                                  "metavar": "S"})
    robot: str = field(default="ares", metadata={"help": "robot id in robot/{robot}/perform", "metavar": "ID"})
    wait: bool = field(default=False, metadata={"help": "wait for the movement to finish and print that event"})
    timeout_s: float = field(default=10.0, metadata={"help": "how long to wait for the reply and, with --wait, the end",
                                                     "metavar": "S"})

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
        if not (0 <= self.rest_s <= 600):
            raise ConfigError(f"rest_s must be in [0, 600] s, got {self.rest_s}")


def request_of(cfg: PerformConfig) -> PerformRequest:
    return PerformRequest(primitive=cfg.primitive, target=cfg.target or None, params=cfg.params or None,
                          duration_s=cfg.duration, id=cfg.id, rest_s=cfg.rest_s)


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
            if event.kind in END_KINDS:
                with arrived:
                    ended[event.id] = event
                    arrived.notify_all()

        left: list[str] = []  # controllers whose liveliness token went away while we waited

        def on_token(sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                left.append(f"{sample.key_expr} left the bus at {time.strftime('%H:%M:%S')}")

        sub = session.declare_subscriber(keys.events(cfg.robot), on_event) if cfg.wait else None
        tokens = session.liveliness().declare_subscriber("service/controller/*", on_token) if cfg.wait else None
        reply = perform(session, cfg.robot, request_of(cfg), cfg.timeout_s)
        if reply is None:
            user, _ = program_credentials(cfg.credentials)
            denied = f", or the router's access control does not let user {user!r} query it" if user else ""
            return _timed_out(session, cfg, f"no reply on {keys.perform(cfg.robot)} within {cfg.timeout_s:g} s",
                              f"no controller answered: start `ares controller` (or `ares demo`){denied}")
        print(reply.model_dump_json(exclude_none=True), flush=True)
        if not reply.accepted:
            return 1
        if not cfg.wait:
            return 0
        with arrived:
            if not arrived.wait_for(lambda: reply.id in ended, cfg.timeout_s):
                why = (f"no end event on {keys.events(cfg.robot)}: " +
                       (f"{'; '.join(left)} and no successor ended {reply.id}" if left else "is the simulator running?"))
                return _timed_out(session, cfg, f"{reply.id} did not finish within {cfg.timeout_s:g} s", why)
            event = ended[reply.id]
        print(event.model_dump_json(exclude_none=True))
        if sub is not None:
            sub.undeclare()
            tokens.undeclare()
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
