"""The ``tracking`` recognizer's settings and its static model (what the filter needs, as arrays).

The model is described in docs/recognition.md ("The tracking model"); in short, a forward filter
over the states

* ``rest`` of each precondition group (the body at the precondition posture), counted in frames
  since it arrived or last moved, so a movement can start only once the rest has been held still
  (``rest_hold_s``),
* ``returning`` to the rest posture of each group (every DOF on the straight line to it, all by
  the same fraction per frame — how the defensive posture brings the body back),
* ``other`` (any other motion: every DOF uniform over its joint range — the reference density
  all likelihoods are ratios against),
* ``after`` of each primitive (a movement has just ended: its end posture, loosening with time),
* *tracks*: one hypothesis per (primitive, onset frame), each a Gaussian over the mixing point
  and the rate of the movement, advancing with time at that rate and scored on every DOF.

:class:`TrackingOptions` holds every setting; each improvement over §V has a switch, so the
evaluation can show an ablation. :class:`StaticModel` packs the body model (``body.py``), the
linearized templates (``templates.py``) and the settings into flat arrays for the kernel.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared.primitive import Primitive
from shared.recognition.body import BodyModel
from shared.recognition.features import DEFAULT_FEATURES, FEATURE_KINDS
from shared.recognition.templates import TemplateSettings, Templates, load_or_build

#: Context tolerance levels: held DOFs are scored at σ² = hold² + noise² + a_L², a_L = CONTEXT_STEP · 2^(L−1)
#: (a_0 = 0), the level nearest (in log) to context_gain × the distance moved — quantized so that
#: a primitive's held DOFs are scored once per level and frame, not once per track.
CONTEXT_LEVELS = 10
#: Frames of 'rest, just arrived' kept apart before the rest counts as held (rest_hold_s / frame).
REST_SLOTS = 16
CONTEXT_STEP_DEG = 0.005

#: The improvements over §V, each an option that can be switched off for the ablation.
IMPROVEMENTS = ("timing", "joint", "whole_body", "tolerance", "rest", "argmax")


#: ``timing_jitter_s`` for a robot paced to the wall clock: one control tick (100 Hz). Under load its
#: controller's commands arrive 1-4 ticks late and the arm lags its plan; without it the tracks of a
#: movement die at the first stall (own recall 50-88 % at 2-20 stalls/s against 94-99 % with it,
#: docs/recognition.md). The lockstep robot (``ares eval``, the demo) needs none.
REALTIME_TIMING_JITTER_S = 0.01


@dataclass(frozen=True)
class TrackingOptions:
    """Settings of the tracking model; every field can be passed to ``make_recognizer``."""

    # ----- improvements (switches)
    timing: bool = field(default=True, metadata={"help": "rate prior from the exemplars' durations "
                                                 "(off: any rate in a wide range, order only)"})
    joint: bool = field(default=True, metadata={"help": "all DOFs share one mixing point and rate "
                                                "(off: each DOF its own)"})
    whole_body: bool = field(default=True, metadata={"help": "score the DOFs a primitive holds still (off: each "
                                                     "primitive a filter over its own DOFs only)"})
    tolerance: bool = field(default=True, metadata={"help": "per-DOF Gaussian tolerance from tracking "
                                                    "error, speed, noise and model error with an outlier floor "
                                                    "(off: the paper's fixed epsilon)"})
    rest: bool = field(default=True, metadata={"help": "movements start only from rest at the precondition "
                                               "posture (off: from any state)"})
    argmax: bool = field(default=True, metadata={"help": "one filter over the vocabulary, decision = most "
                                                 "probable class (off: one filter per primitive, P > threshold)"})
    # ----- tolerances (degrees) and noise; defaults measured on the simulated robot (docs/recognition.md)
    hold_tolerance_deg: float = 0.01  # DOFs at the precondition posture: at rest, a primitive's context
    # before it moves, and its own DOFs before they have moved — one tolerance for all three, so a
    # starting movement and the rest it starts from are judged alike until the movement moves
    tracking_gain: float = 0.035  # a moving DOF's tracking error grows with its distance from the start …
    tracking_max_deg: float = 0.3  # … up to this (the robot's measured tracking error)
    context_gain: float = 0.002  # held DOFs deflect by this × the RMS distance the primitive's DOFs moved
    still_speed_deg_s: float = 0.2  # a rest counts as held only while still: no DOF moving faster than …
    still_sigmas: float = 4.0  # … this many × (this speed × frame + noise) between frames
    rest_hold_s: float = 0.05  # a movement starts from a rest held this long (the body settles first) …
    early_onset_factor: float = 1e-3  # … an earlier start is a priori this much less likely (0: never)
    timing_jitter_s: float = 0.0  # the body runs this much (σ, s) ahead of or behind a track's clock: a
    # moving DOF's σ grows by this × its speed. 0 for the lockstep robot; 0.01 (one control tick) for a
    # controller that misses ticks under load (real-time pace), see docs/recognition.md
    response_delay_s: float = 0.001  # the body follows a movement's plan this much later (the robot's
    # servos; the end-timing optimum on the ares training set, seed 1); movements end on the plan's clock
    noise_deg: float | None = None  # joint noise; None: estimated online from each stream
    outlier_probability: float = 1e-3  # a DOF-frame far from every template costs log(this), no more …
    outlier_fraction: float = 0.05  # … for at most this share of the DOFs a state scores in one frame
    epsilon_deg: float = 0.75  # the tolerance when ``tolerance`` is off (§V-B)
    # ----- primitives performed by people (fitted from motion capture; features.py)
    people_features: str = field(default=DEFAULT_FEATURES, metadata={"help": "how a primitive performed by "
                                 "people sees the arm: 'reach' (fist distance and height, elbow bend) or "
                                 "'position' (the fist in the chest frame, elbow bend)"})
    people_duration_factor: float = 1.0  # people's duration prior: [D_min / this, D_max · this] of the exemplars
    # (CMU 02 punches in 0.38–0.49 s, the other strike actors in 0.07–0.34 s: docs/recognition.md)
    # ----- timing
    duration_slack: float = 0.0  # widen the exemplars' duration range by this fraction each way (prior) …
    duration_limit: float = 0.25  # … and drop a track whose estimated duration leaves it by more than this
    free_duration_factor: tuple[float, float] = (1.0 / 3.0, 10.0)  # timing off: [D_min / 3, 10 D_max]
    # ----- transition rates (per second) between the filter's states
    onset_rate_hz: float = 1.0  # rest → a movement (shared by the primitives of a rest group)
    rest_leave_rate_hz: float = 0.2  # rest → other motion, returning → other motion
    rest_enter_rate_hz: float = 1.0  # other motion → returning to the rest posture
    settle_rate_hz: float = 100.0  # returning → rest (once the body is there, at once)
    return_time_s: float = 2.0  # returning means approaching: the offset shrinks at least as e^(−t / this)
    after_rate_hz: float = 3.0  # after a movement → returning to the rest posture
    after_speed_deg_s: float = 30.0  # the after state's end posture loosens at this speed
    # ----- decision and pruning
    threshold: float = 0.5  # ``argmax`` off: decide a primitive when its probability exceeds this
    bias: tuple[float, ...] = ()  # log-odds added to each primitive's score (calibration); () = zeros
    beam: float = 25.0  # tracks less probable than e^-beam are dropped
    max_tracks: int = 256  # per stream: the least probable go first
    n: int | None = None  # accepted for the interface (the paper's window); the filter uses all history
    templates: TemplateSettings = TemplateSettings()
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.people_duration_factor, (int, float)) and math.isfinite(self.people_duration_factor)
                and self.people_duration_factor >= 1):
            raise ValueError(f"people_duration_factor must be a finite number >= 1, got {self.people_duration_factor!r}")
        positive = ("hold_tolerance_deg", "still_speed_deg_s", "still_sigmas", "settle_rate_hz", "return_time_s",
                    "epsilon_deg",
                    "onset_rate_hz", "after_rate_hz", "beam")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("tracking_gain", "tracking_max_deg", "context_gain", "rest_hold_s", "response_delay_s",
                     "duration_limit", "timing_jitter_s", "rest_leave_rate_hz", "rest_enter_rate_hz", "after_speed_deg_s",
                     "duration_slack"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.noise_deg is not None and not (math.isfinite(self.noise_deg) and self.noise_deg >= 0):
            raise ValueError(f"noise_deg must be None or >= 0, got {self.noise_deg!r}")
        if not 0 <= self.early_onset_factor <= 1:
            raise ValueError(f"early_onset_factor must be in [0, 1], got {self.early_onset_factor!r}")
        if not 0 <= self.outlier_fraction < 1:
            raise ValueError(f"outlier_fraction must be in [0, 1), got {self.outlier_fraction!r}")
        if not 0 < self.outlier_probability < 1:
            raise ValueError(f"outlier_probability must be in (0, 1), got {self.outlier_probability!r}")
        if not 0 <= self.threshold < 1:
            raise ValueError(f"threshold must be in [0, 1), got {self.threshold!r}")
        if not 1 <= self.max_tracks <= 1 << 16:
            raise ValueError(f"max_tracks must be in [1, 65536], got {self.max_tracks!r}")
        if self.people_features not in FEATURE_KINDS:
            raise ValueError(f"people_features must be one of {sorted(FEATURE_KINDS)}, got {self.people_features!r}")
        lo, hi = self.free_duration_factor
        if not 0 < lo <= 1 <= hi:
            raise ValueError(f"free_duration_factor must satisfy 0 < lo <= 1 <= hi, got {self.free_duration_factor}")

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> TrackingOptions:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise TypeError(f"unknown tracking option(s) {unknown}; known: {sorted(names)}")
        kw = dict(kwargs)
        if isinstance(kw.get("templates"), dict):
            kw["templates"] = TemplateSettings(**kw["templates"])
        if "bias" in kw:
            kw["bias"] = tuple(float(b) for b in kw["bias"])
        if "free_duration_factor" in kw:
            kw["free_duration_factor"] = tuple(float(b) for b in kw["free_duration_factor"])
        return cls(**kw)


@dataclass
class PrimitiveModel:
    """One primitive's part of the static model."""

    primitive: Primitive
    templates: Templates
    rate_lo: float  # log-rate prior range, log(1 / duration_s)
    rate_hi: float
    people: bool = False  # fitted from motion capture: seen through features, its tolerance from the data


@dataclass
class StaticModel:
    """Everything the filter reads and never writes."""

    body: BodyModel
    options: TrackingOptions
    prims: list[PrimitiveModel]
    log_other: np.ndarray  # (B,) log density of each column under 'other motion'
    limits: np.ndarray  # (J, 2) of the joint columns

    @classmethod
    def build(cls, primitives: list[Primitive], options: TrackingOptions) -> StaticModel:
        hold = math.radians(options.hold_tolerance_deg if options.tolerance else options.epsilon_deg) ** 2
        body = BodyModel.build(primitives, whole_body=options.whole_body, hold_var=hold,
                               features=options.people_features)
        from shared.robot import Robot
        from shared import ares

        limits_all = Robot.load().limits
        full = {d: i for i, d in enumerate(ares.DOF_NAMES)}
        prims = []
        for p, view in zip(primitives, body.views):
            lim = limits_all[[full[d] for d in p.dofs]]
            tpl = load_or_build(p, lim, options.templates, options.cache_dir, view)
            d_lo, d_hi = (float(x) for x in tpl.durations)
            if options.timing:
                d_lo, d_hi = d_lo * (1.0 - options.duration_slack), d_hi * (1.0 + options.duration_slack)
            else:
                d_lo, d_hi = d_lo * options.free_duration_factor[0], d_hi * options.free_duration_factor[1]
            if view is not None and options.timing:
                d_lo, d_hi = d_lo / options.people_duration_factor, d_hi * options.people_duration_factor
            if d_lo <= 0:
                raise ValueError(f"{p.name}: duration range must stay positive (duration_slack too large)")
            prims.append(PrimitiveModel(p, tpl, rate_lo=math.log(1.0 / d_hi), rate_hi=math.log(1.0 / d_lo),
                                        people=view is not None))
        return cls(body=body, options=options, prims=prims, log_other=body.log_other, limits=body.limits())
