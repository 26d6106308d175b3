"""Every JSON message type on the bus, as pydantic models (one schema each, see shared/schemas/).

Joint frames are binary (shared.codec); :class:`JointStateRecord` is their JSON form for MCAP.
Encode and decode only through :func:`shared.codec.encode_message` / :func:`~shared.codec.decode_message`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


RejectCode = Literal[
    "malformed", "unknown_primitive", "out_of_range", "bad_duration", "queue_full", "not_ready", "internal"
]


class PerformRequest(Message):
    """Ask the controller to perform a primitive: by mixing parameters, by a target, or at the default."""

    primitive: str = Field(description="primitive name, e.g. jab")
    params: list[FiniteFloat] | None = Field(default=None, description="mixing parameters (adverb values)")
    target: list[FiniteFloat] | None = Field(default=None, min_length=3, max_length=3,
                                             description="effector target xyz in the world frame, metres")
    duration_s: FiniteFloat | None = Field(default=None, description="duration; default interpolated from exemplars")
    id: str | None = Field(default=None, max_length=128, description="client-chosen id; generated if absent")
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
    id: str
    primitive: str
    code: RejectCode | None = None
    reason: str | None = None
    duration_s: FiniteFloat | None = None
    params: list[FiniteFloat] | None = None
    queue_position: int | None = None
    sim_time: FiniteFloat | None = None


EventKind = Literal["accepted", "started", "finished", "rejected", "preempted", "posture_achieved", "posture_lost"]


class ControllerEvent(Message):
    kind: EventKind
    id: str = ""
    primitive: str = ""
    sim_time: FiniteFloat
    duration_s: FiniteFloat | None = None
    start_time: FiniteFloat | None = None
    params: list[FiniteFloat] | None = None
    target: list[FiniteFloat] | None = None
    code: RejectCode | None = None
    detail: str = ""


class RecognitionResult(Message):
    """P(C|X) of one primitive for the latest frame of one stream (§V)."""

    source: str
    stream: str
    primitive: str
    seq: int
    stamp: FiniteFloat = Field(description="time of the classified frame (sim or source time), s")
    probability: FiniteFloat = Field(ge=0.0, le=1.0)
    log_likelihood_ratio: FiniteFloat = Field(description="log P(X|C) - log P(X|not C), natural log")
    decision: bool
    phase: FiniteFloat = Field(description="estimated normalized time in [0, 1] of the latest frame")
    n: int = Field(ge=1, description="time points in the window")
    frames: int = Field(ge=0, description="frames of the stream seen so far (window filled when >= n)")


class DecisionEvent(Message):
    source: str
    stream: str
    primitive: str
    seq: int
    stamp: FiniteFloat
    decision: bool
    probability: FiniteFloat


class Prediction(Message):
    """The rest of a movement of one stream, fitted to the frames seen so far (§III: least squares
    against the interpolator's output over the mixing parameters, the start and the duration)."""

    source: str
    stream: str
    primitive: str
    seq: int = Field(description="seq of the newest frame the fit used")
    stamp: FiniteFloat = Field(description="time of the newest frame the fit used (sim or source time), s")
    params: list[FiniteFloat] = Field(description="fitted mixing parameters (adverb values, the primitive's order)")
    phase: FiniteFloat = Field(description="fitted normalized time of the newest frame, in [0, 1]")
    residual_rad: FiniteFloat = Field(description="RMS of observed minus fitted angles over the fitted frames, rad")
    dofs: list[str]
    times: list[FiniteFloat] = Field(description="future times of the predicted rest, s; the last is the predicted end")
    positions: list[list[FiniteFloat]] = Field(description="[time][dof] predicted angles, rad")
    start_time: FiniteFloat | None = Field(default=None, description="fitted start of the movement, s (stamp's clock)")
    duration_s: FiniteFloat | None = Field(default=None, description="fitted duration of the movement, s")
    effector: str | None = Field(default=None, description="site whose end position is predicted, e.g. l_fist")
    end_position: list[FiniteFloat] | None = Field(default=None, min_length=3, max_length=3, description=(
        "predicted effector position at the end, world frame, m (forward kinematics of the predicted end "
        "angles with the stream's newest posture elsewhere)"))
    frames: int = Field(default=0, ge=0, description="frames in the fit")
    movement: int = Field(default=0, ge=0, description="number of this movement of the stream and primitive")
    final: bool = Field(default=False, description="the movement has ended: the fit covers all of it, no more updates")


class ErrorReport(Message):
    """What a service rejected and why. Bad payloads are reported, never fatal."""

    service: str
    instance: str = ""
    key: str = Field(default="", description="key the offending input arrived on")
    code: str = Field(description="short machine-readable reason, e.g. decode, unknown_joint, nan")
    detail: str
    wall_time: FiniteFloat
    count: int = Field(default=1, ge=1, description="occurrences folded into this report")


class ServiceStats(Message):
    service: str
    instance: str
    wall_time: FiniteFloat
    uptime_s: FiniteFloat
    counters: dict[str, int] = Field(default_factory=dict)
    gauges: dict[str, float] = Field(default_factory=dict)


class JointStateRecord(Message):
    """JSON form of a binary JointState / JointCommand, as recorded into MCAP."""

    kind: Literal["state", "command"] = "state"
    stream: str = ""
    seq: int
    stamp: FiniteFloat
    names: list[str]
    positions: list[float]
    velocities: list[float] | None = None
    kp: list[float] | None = None
    source: str = ""
    frame: int = -1


#: Every JSON message type, by schema name (the recorder and the schema files use this table).
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        PerformRequest, PerformReply, ControllerEvent, RecognitionResult, DecisionEvent,
        Prediction, ErrorReport, ServiceStats, JointStateRecord,
    )
}


def json_schema(cls: type[BaseModel]) -> dict[str, Any]:
    schema = cls.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema
