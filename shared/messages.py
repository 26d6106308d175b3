"""Every JSON message type on the bus, as pydantic models (one schema each, see shared/schemas/).

Joint frames are binary (shared.codec); :class:`JointStateRecord` is their JSON form for MCAP.
Encode and decode only through :func:`shared.codec.encode_message` / :func:`~shared.codec.decode_message`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared import limits

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
#: A time in seconds (sim, source or wall time) within shared.limits: a 1e300 stamp never decodes.
Time = Annotated[float, Field(ge=0.0, le=limits.MAX_TIME_S, allow_inf_nan=False)]
Seq = Annotated[int, Field(ge=0, le=limits.MAX_SEQ)]
Name = Annotated[str, Field(max_length=limits.MAX_NAME_CHARS)]
Id = Annotated[str, Field(max_length=limits.MAX_ID_CHARS)]
Detail = Annotated[str, Field(max_length=limits.MAX_DETAIL_CHARS)]


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


RejectCode = Literal[
    "malformed", "unknown_primitive", "out_of_range", "bad_duration", "queue_full", "not_ready", "internal"
]


class PerformRequest(Message):
    """Ask the controller to perform a primitive: by mixing parameters, by a target, or at the default."""

    primitive: Name = Field(description="primitive name, e.g. jab")
    params: list[FiniteFloat] | None = Field(default=None, max_length=limits.MAX_PARAMS,
                                             description="mixing parameters (adverb values)")
    target: list[FiniteFloat] | None = Field(default=None, min_length=3, max_length=3,
                                             description="effector target xyz in the world frame, metres")
    duration_s: FiniteFloat | None = Field(default=None, description="duration; default interpolated from exemplars")
    id: Id | None = Field(default=None, description="client-chosen id; generated if absent")
    rest_s: FiniteFloat = Field(default=0.0, ge=0.0, le=600.0,
                                description="hold the precondition posture (the guard) this long, in sim seconds, "
                                            "before starting; 0 = start as soon as it is achieved")

    @model_validator(mode="after")
    def _one_of(self) -> PerformRequest:
        if self.params is not None and self.target is not None:
            raise ValueError("give either params or target, not both")
        return self


class PerformReply(Message):
    accepted: bool
    id: Id
    primitive: Name
    code: RejectCode | None = None
    reason: Detail | None = None
    duration_s: FiniteFloat | None = None
    params: list[FiniteFloat] | None = Field(default=None, max_length=limits.MAX_PARAMS)
    queue_position: int | None = None
    sim_time: Time | None = None


EventKind = Literal["accepted", "started", "finished", "rejected", "preempted", "aborted", "expired",
                    "posture_achieved", "posture_lost"]
#: The kinds that end a request for good: ``ares perform --wait`` waits for one of these.
END_KINDS = ("finished", "preempted", "aborted", "expired")


class ControllerEvent(Message):
    kind: EventKind
    id: Id = ""
    primitive: Name = ""
    sim_time: Time
    duration_s: Time | None = None
    start_time: Time | None = None
    params: list[FiniteFloat] | None = Field(default=None, max_length=limits.MAX_PARAMS)
    target: list[FiniteFloat] | None = Field(default=None, max_length=3)
    code: RejectCode | None = None
    detail: Detail = ""


class RecognitionResult(Message):
    """P(C|X) of one primitive for the latest frame of one stream (§V)."""

    source: Name
    stream: Name
    primitive: Name
    seq: Seq
    stamp: Time = Field(description="time of the classified frame (sim or source time), s")
    probability: FiniteFloat = Field(ge=0.0, le=1.0)
    log_likelihood_ratio: FiniteFloat = Field(description="log P(X|C) - log P(X|not C), natural log")
    decision: bool
    phase: FiniteFloat = Field(description="estimated normalized time in [0, 1] of the latest frame")
    n: int = Field(ge=1, description="time points in the window")
    frames: int = Field(ge=0, description="frames of the stream seen so far (window filled when >= n)")
    mixing: list[FiniteFloat] | None = Field(
        default=None, description="estimated mixing parameters (the primitive's adverbs, in its order), when "
                                  "the model estimates them and the primitive is probable enough")
    duration_s: FiniteFloat | None = Field(default=None, gt=0,
                                           description="estimated duration of the movement, s (as mixing)")


class RecognitionBatch(Message):
    """Every hosted primitive's result for a run of frames of one stream, in one message (the
    classifier's combined key ``recognition/{source}/{stream}``). Rows are frames (T), columns the
    ``primitives`` (k), in that order. ``counter`` numbers this classifier instance's messages for the
    stream 1, 2, 3, … without gaps, so a subscriber sees a lost message as a jump (it restarts at 1
    when the instance starts tracking the stream again: key on ``instance`` too)."""

    source: Name
    stream: Name
    instance: Id = Field(description="the classifier instance that classified the frames")
    model: Name = Field(description="recognizer model, e.g. tracking or paper")
    primitives: list[Name] = Field(min_length=1, max_length=limits.MAX_BATCH_PRIMITIVES)
    counter: int = Field(ge=1, le=limits.MAX_SEQ, description="this message's number among the instance's for the stream")
    seq: list[Seq] = Field(min_length=1, max_length=limits.MAX_BATCH_FRAMES, description="seq of each frame")
    stamp: list[Time] = Field(description="time of each frame (sim or source time), s")
    frames: list[Annotated[int, Field(ge=1)]] = Field(description="each frame's number in the stream since its last reset")
    probability: list[list[Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]]] = Field(
        description="[frame][primitive] P(primitive | frames so far)")
    log_likelihood_ratio: list[list[FiniteFloat]] = Field(description="[frame][primitive], natural log")
    decision: list[list[bool]] = Field(description="[frame][primitive]; with the tracking model at most one true per frame")
    phase: list[list[FiniteFloat]] = Field(description="[frame][primitive] estimated normalized time in [0, 1]")
    mixing: list[list[Annotated[list[FiniteFloat], Field(max_length=limits.MAX_PARAMS)] | None]] | None = Field(
        default=None, description="[frame][primitive] estimated mixing parameters (null where the primitive is "
                                  "too improbable); absent when the model has no such estimate")
    duration_s: list[list[FiniteFloat | None]] | None = Field(
        default=None, description="[frame][primitive] estimated duration, s (null as mixing)")

    @model_validator(mode="after")
    def _shapes(self) -> RecognitionBatch:
        t, k = len(self.seq), len(self.primitives)
        if len(set(self.primitives)) != k:
            raise ValueError("primitives must be distinct")
        for name in ("stamp", "frames"):
            if len(getattr(self, name)) != t:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries for {t} frames")
        for name in ("probability", "log_likelihood_ratio", "decision", "phase", "mixing", "duration_s"):
            rows = getattr(self, name)
            if rows is None:
                continue
            if len(rows) != t or any(len(r) != k for r in rows):
                raise ValueError(f"{name} must be {t} frames x {k} primitives")
        return self

    def result(self, row: int, primitive: str, n: int = 1) -> RecognitionResult:
        """One frame's result for one primitive, as on the per-primitive key (``n`` as the classifier's)."""
        j = self.primitives.index(primitive)
        mixing = self.mixing[row][j] if self.mixing is not None else None
        duration = self.duration_s[row][j] if self.duration_s is not None else None
        return RecognitionResult(source=self.source, stream=self.stream, primitive=primitive, seq=self.seq[row],
                                 stamp=self.stamp[row], probability=self.probability[row][j],
                                 log_likelihood_ratio=self.log_likelihood_ratio[row][j],
                                 decision=self.decision[row][j], phase=self.phase[row][j], n=n,
                                 frames=self.frames[row], mixing=mixing, duration_s=duration)


class DecisionEvent(Message):
    source: Name
    stream: Name
    primitive: Name
    seq: Seq
    stamp: Time
    decision: bool
    probability: FiniteFloat


class Prediction(Message):
    """The rest of a movement of one stream, fitted to the frames seen so far (§III: least squares
    against the interpolator's output over the mixing parameters, the start and the duration)."""

    source: Name
    stream: Name
    primitive: Name
    seq: Seq = Field(description="seq of the newest frame the fit used")
    stamp: Time = Field(description="time of the newest frame the fit used (sim or source time), s")
    params: list[FiniteFloat] = Field(max_length=limits.MAX_PARAMS,
                                      description="fitted mixing parameters (adverb values, the primitive's order)")
    phase: FiniteFloat = Field(description="fitted normalized time of the newest frame, in [0, 1]")
    residual_rad: FiniteFloat = Field(description="RMS of observed minus fitted angles over the fitted frames, rad")
    dofs: list[Name] = Field(max_length=limits.MAX_JOINTS)
    times: list[Time] = Field(description="future times of the predicted rest, s; the last is the predicted end")
    positions: list[list[FiniteFloat]] = Field(description="[time][dof] predicted angles, rad")
    start_time: FiniteFloat | None = Field(default=None, description="fitted start of the movement, s (stamp's clock)")
    duration_s: FiniteFloat | None = Field(default=None, description="fitted duration of the movement, s")
    effector: Name | None = Field(default=None, description="site whose end position is predicted, e.g. l_fist")
    end_position: list[FiniteFloat] | None = Field(default=None, min_length=3, max_length=3, description=(
        "predicted effector position at the end, world frame, m (forward kinematics of the predicted end "
        "angles with the stream's newest posture elsewhere)"))
    frames: int = Field(default=0, ge=0, description="frames in the fit")
    movement: int = Field(default=0, ge=0, description="number of this movement of the stream and primitive")
    final: bool = Field(default=False, description="the movement has ended: the fit covers all of it, no more updates")


class ErrorReport(Message):
    """What a service rejected and why. Bad payloads are reported, never fatal."""

    service: Name
    instance: Id = ""
    key: str = Field(default="", max_length=limits.MAX_KEY_CHARS, description="key the offending input arrived on")
    code: Name = Field(description="short machine-readable reason, e.g. decode, unknown_joint, nan")
    detail: Detail
    wall_time: Time
    count: int = Field(default=1, ge=1, description="occurrences folded into this report")


class ServiceStats(Message):
    service: Name
    instance: Id
    wall_time: Time
    uptime_s: Time
    counters: dict[str, int] = Field(default_factory=dict)
    gauges: dict[str, float] = Field(default_factory=dict)


class JointStateRecord(Message):
    """JSON form of a binary JointState / JointCommand, as recorded into MCAP."""

    kind: Literal["state", "command"] = "state"
    stream: Name = ""
    seq: Seq
    stamp: Time
    names: list[Name] = Field(max_length=limits.MAX_JOINTS)
    positions: list[float]
    velocities: list[float] | None = None
    kp: list[float] | None = None
    source: str = Field(default="", max_length=limits.MAX_SOURCE_BYTES)
    frame: int = -1


#: Every JSON message type, by schema name (the recorder and the schema files use this table).
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        PerformRequest, PerformReply, ControllerEvent, RecognitionResult, RecognitionBatch, DecisionEvent,
        Prediction, ErrorReport, ServiceStats, JointStateRecord,
    )
}


def json_schema(cls: type[BaseModel]) -> dict[str, Any]:
    schema = cls.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema
