"""``ares imitate --stream SOURCE/STREAM``: the robot performs back the movements it saw on a stream.

Subscribes to ``prediction/{source}/{stream}/*`` (the predictor's output). When a movement on that
stream has ended (a final prediction), it waits ``--grace-s`` for the other primitives' finals of
the same movement, takes the one fitting best and — if its RMS residual is under
``--max-rms-deg`` — asks the controller (``robot/{robot}/perform``) for the same primitive with the
fitted parameters and duration: by default aimed at the effector's predicted end position
(``--by target``), or with the fitted adverbs as mixing parameters (``--by params``); see :mod:`shared.prediction.imitation`. Every decision is logged; counters on
the stats key; rejected requests and bad payloads on ``service/imitator/{instance}/errors``.

The robot's own stream (``robot/{robot}``) cannot be imitated: each copy would be seen and copied again.

Run: ``ares imitate --stream mocap/jab_copy --connect tcp/127.0.0.1:7447``
"""

from __future__ import annotations

import queue
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared import keys
from shared.codec import CodecError, decode_message
from shared.config import ConfigError, ServiceConfig, load_config
from shared.messages import Prediction
from shared.primitive import PRIMITIVES_DIR
from shared.prediction.imitation import BY, ImitationPlanner, ImitationSettings, PrimitiveRanges
from shared.service import Service
from shared.control.client import perform


@dataclass
class ImitatorConfig(ServiceConfig):
    """The robot performs back the movements seen on one stream (docs/prediction.md).

    examples:
      ares imitate --stream mocap/human
      ares imitate --stream mocap/jab_copy --connect tcp/127.0.0.1:7447
    """

    stream: str = field(default="", metadata={"help": "the stream to imitate, SOURCE/STREAM (e.g. mocap/jab_copy)"})
    by: str = field(default="target", metadata={"help": "target (the predicted end position) or params (the fitted adverbs)",
                                                  "choices": list(BY)})
    max_rms_deg: float = field(default=ImitationSettings.max_rms_deg, metadata={
        "help": "do not imitate a movement whose best fit is worse than this (RMS, degrees)"})
    grace_s: float = field(default=ImitationSettings.grace_s, metadata={
        "help": "wait this long (wall) for the other primitives' final predictions of a movement"})
    min_duration_s: float = field(default=ImitationSettings.min_duration_s, metadata={"help": "shortest duration asked for"})
    max_duration_s: float = field(default=ImitationSettings.max_duration_s, metadata={"help": "longest duration asked for"})
    perform_timeout_s: float = field(default=5.0, metadata={"help": "how long to wait for the controller's reply"})
    primitives_dir: str = field(default=str(PRIMITIVES_DIR), metadata={
        "help": "the controller's primitive files: targets just outside a primitive's range are clipped into it"})

    def __post_init__(self) -> None:
        super().__post_init__()
        parts = self.stream.split("/")
        if len(parts) != 2:
            raise ConfigError(f"--stream must be SOURCE/STREAM, e.g. mocap/jab_copy, got {self.stream!r}")
        try:
            keys.chunk(parts[0], "source")
            keys.chunk(parts[1], "stream")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if parts == ["robot", self.robot]:
            raise ConfigError(f"the robot's own stream robot/{self.robot} cannot be imitated (it would copy its copies)")
        try:
            self.settings()
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if not self.perform_timeout_s > 0:
            raise ConfigError("perform_timeout_s must be > 0")

    def settings(self) -> ImitationSettings:
        return ImitationSettings(by=self.by, max_rms_deg=self.max_rms_deg, grace_s=self.grace_s,
                                 min_duration_s=self.min_duration_s, max_duration_s=self.max_duration_s)


class ImitatorService(Service):
    name = "imitator"

    def __init__(self, config: ImitatorConfig, planner: ImitationPlanner) -> None:
        super().__init__(config)
        self.cfg = config
        self.planner = planner
        self.source, self.stream = config.stream.split("/")
        self.key = f"prediction/{self.source}/{self.stream}/*"
        self.inbox: queue.Queue = queue.Queue(4096)
        self._sub = None
        for name in ("predictions_in", "finals_in", "imitations_requested", "imitations_accepted", "not_imitated"):
            self.counters[name] = 0

    def start(self) -> None:
        self._sub = self.session.declare_subscriber(self.key, self._on_prediction)
        self.log.info("imitating %s/%s (by %s) through %s", self.source, self.stream, self.cfg.by,
                      keys.perform(self.cfg.robot))

    def _on_prediction(self, sample) -> None:
        try:
            self.inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            self.report_error("queue_full", "prediction queue full: prediction dropped", str(sample.key_expr))

    def step(self) -> float:
        while True:
            try:
                key, payload = self.inbox.get_nowait()
            except queue.Empty:
                break
            self.counters["predictions_in"] += 1
            try:
                prediction = decode_message(Prediction, payload)
            except CodecError as exc:
                self.report_error("decode", str(exc), key)
                continue
            if self.planner.add(prediction, time.monotonic()):
                self.counters["finals_in"] += 1
        for choice in self.planner.due(time.monotonic()):
            if choice.request is None:
                self.counters["not_imitated"] += 1
                self.log.info("movement %d of %s/%s not imitated: %s", choice.chosen.movement, self.source,
                              self.stream, choice.reason)
                continue
            self.counters["imitations_requested"] += 1
            request = choice.request
            self.log.info("imitating %s/%s: %s; asking for %s %s, %.3f s (%s)", self.source, self.stream,
                          choice.reason, request.primitive,
                          "target " + str([round(x, 3) for x in request.target]) if request.target else
                          "params " + str([round(x, 3) for x in request.params]), request.duration_s, request.id)
            reply = perform(self.session, self.cfg.robot, request, self.cfg.perform_timeout_s)
            if reply is None:
                self.report_error("no_reply", f"no reply on {keys.perform(self.cfg.robot)} within "
                                  f"{self.cfg.perform_timeout_s} s for {request.id}", keys.perform(self.cfg.robot))
            elif not reply.accepted:
                self.report_error(reply.code or "rejected", f"{request.id}: {reply.reason}", keys.perform(self.cfg.robot))
            else:
                self.counters["imitations_accepted"] += 1
        return 0.01

    def shutdown(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(ImitatorConfig, argv, prog="ares imitate")
    planner = ImitationPlanner(cfg.settings(), PrimitiveRanges(Path(cfg.primitives_dir)))
    return ImitatorService(cfg, planner).run()
