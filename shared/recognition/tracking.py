"""The ``tracking`` recognizer: the Python side of the compiled forward filter.

Usage::

    rec = make_recognizer("tracking", prims)            # or TrackingRecognizer(prims, joint=False, …)
    state = rec.new_stream()
    out = rec.batch(frames, times, state)                # frames (T, len(rec.dof_names)) rad, times (T,) s
    out.decision, out.probability, out.phase, out.mixing, out.duration
    row = rec.push(state, frame, t)                      # one frame: a RecognizerOutput of length 1

With ``argmax`` (the default) one filter covers the whole vocabulary and decides the most probable
class (a primitive, or none); with ``argmax=False`` each primitive has a filter of its own (its own
rest, other and after states) and is decided alone, P > ``threshold`` — the paper's independent
classifiers, kept for the ablation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from shared.primitive import Primitive
from shared.recognition import tracking_kernels as K
from shared.recognition.tracking_model import (
    CONTEXT_LEVELS,
    CONTEXT_STEP_DEG,
    REST_SLOTS,
    StaticModel,
    TrackingOptions,
)

#: Re-linearize a track's rate when its estimate moved this far (log units).
RATE_HOP = 0.02
#: Mixing parameters and duration are reported for a primitive at least this probable.
MIXING_MIN_PROBABILITY = 0.01
NOISE_TIME_S = 1.0  # the online noise estimate forgets with this time constant
NOISE_MAX_DEG = 5.0


class _Arrays:
    """Appends arrays and remembers where each starts (to build the kernel's flat buffers)."""

    def __init__(self, dtype) -> None:
        self.parts: list[np.ndarray] = []
        self.size = 0
        self.dtype = dtype

    def add(self, values) -> int:
        arr = np.ascontiguousarray(np.asarray(values, dtype=self.dtype).ravel())
        start = self.size
        self.parts.append(arr)
        self.size += arr.size
        return start

    def array(self) -> np.ndarray:
        return np.concatenate(self.parts) if self.parts else np.zeros(0, dtype=self.dtype)


@dataclass
class PackedFilter:
    """One filter's static arrays for the kernel; ``columns`` picks its body model's inputs from the
    recognizer's frames (the body model turns them into its columns: joints, then features)."""

    model: StaticModel
    fpar: np.ndarray
    ipar: np.ndarray
    fdat: np.ndarray
    layout: dict[str, int]
    lay: np.ndarray  # int64 offsets of the state parts, in the kernel's order
    columns: np.ndarray  # where this filter's body DOFs are among the recognizer's columns
    primitives: np.ndarray  # which of the recognizer's primitives this filter covers


def pack(model: StaticModel, columns: np.ndarray, primitives: np.ndarray) -> PackedFilter:
    o = model.options
    body = model.body
    k = len(model.prims)
    comps = [pm.templates.components for pm in model.prims]
    pmax = max(comps) + 1
    jmax = max(len(x) for x in body.own)
    smax = max(pm.templates.grid_adverbs.shape[1] for pm in model.prims)
    frac = o.outlier_fraction if o.tolerance else 0.0
    counts = [len(g.dofs) for g in body.groups] + [len(own) + len(ctx) for own, ctx in zip(body.own, body.context)]
    mmax = max(1, max(int(frac * c) for c in counts))
    cap = o.max_tracks + k
    fdat, idx = _Arrays(np.float64), _Arrays(np.int64)
    header = np.zeros(K.I_HEADER, dtype=np.int64)
    idx.add(header)  # placeholder, filled below
    log_other_off = fdat.add(model.log_other)
    bias = np.zeros(k) if not o.bias else np.asarray(o.bias, dtype=np.float64)
    if bias.shape != (k,):
        raise ValueError(f"bias needs one value per primitive ({k}), got {len(o.bias)}")
    bias_off = fdat.add(bias)
    hold_off = fdat.add(body.hold_var)
    gain_off = fdat.add(body.noise_gain)
    prim_base = idx.add(np.zeros(k * K.PR_SIZE))
    group_base = idx.add(np.zeros(len(body.groups) * K.GR_SIZE))
    prim_rec = np.zeros((k, K.PR_SIZE), dtype=np.int64)
    ctx_sets: dict[tuple, int] = {}
    for i, pm in enumerate(model.prims):
        tpl = pm.templates
        own, ctx, ctx_val = body.own[i], body.context[i], body.context_values[i]
        key = (tuple(ctx.tolist()), tuple(np.round(ctx_val, 15).tolist()), len(own))
        ctx_sets.setdefault(key, len(ctx_sets))
        width = max(pm.rate_hi - pm.rate_lo, 1e-6)
        lam = np.concatenate([1.0 / tpl.prior_var, [12.0 / width**2]])
        prim_rec[i] = [0] * K.PR_SIZE
        prim_rec[i, K.PR_OWN] = idx.add(own)
        prim_rec[i, K.PR_J] = len(own)
        prim_rec[i, K.PR_CTX] = idx.add(ctx)
        prim_rec[i, K.PR_CTX_LEN] = len(ctx)
        prim_rec[i, K.PR_CTX_VAL] = fdat.add(ctx_val)
        prim_rec[i, K.PR_GROUP] = body.group[i]
        prim_rec[i, K.PR_K] = tpl.components
        prim_rec[i, K.PR_G] = tpl.phase_points
        prim_rec[i, K.PR_TAB] = fdat.add(tpl.table)
        prim_rec[i, K.PR_LAM] = fdat.add(lam)
        prim_rec[i, K.PR_GRID_N] = tpl.grid_coeffs.shape[0]
        prim_rec[i, K.PR_GRID_C] = fdat.add(tpl.grid_coeffs)
        prim_rec[i, K.PR_GRID_A] = fdat.add(tpl.grid_adverbs)
        prim_rec[i, K.PR_S] = tpl.grid_adverbs.shape[1]
        prim_rec[i, K.PR_RATE] = fdat.add([pm.rate_lo, pm.rate_hi])
        prim_rec[i, K.PR_CTX_SET] = ctx_sets[key]
        prim_rec[i, K.PR_PEOPLE] = 1 if pm.people else 0
    group_rec = np.zeros((len(body.groups), K.GR_SIZE), dtype=np.int64)
    for gi, g in enumerate(body.groups):
        group_rec[gi, K.GR_DOFS] = idx.add(g.dofs)
        group_rec[gi, K.GR_LEN] = len(g.dofs)
        group_rec[gi, K.GR_VAL] = fdat.add(g.values)
        group_rec[gi, K.GR_NPRIM] = sum(1 for x in body.group if x == gi)
        group_rec[gi, K.GR_HELD] = 1 if g.held else 0
    ipar = idx.array()
    ipar[prim_base: prim_base + prim_rec.size] = prim_rec.ravel()
    ipar[group_base: group_base + group_rec.size] = group_rec.ravel()
    for field, value in ((K.I_B, len(body.dof_names)), (K.I_K, k), (K.I_G, len(body.groups)), (K.I_PMAX, pmax),
                         (K.I_JMAX, jmax), (K.I_CAP, cap), (K.I_SLOTS, REST_SLOTS), (K.I_SMAX, smax),
                         (K.I_LEVELS, CONTEXT_LEVELS), (K.I_MMAX, mmax), (K.I_MAXTRACKS, o.max_tracks),
                         (K.I_NCTX, len(ctx_sets)), (K.I_LOG_OTHER, log_other_off), (K.I_BIAS, bias_off),
                         (K.I_PRIM_BASE, prim_base), (K.I_GROUP_BASE, group_base), (K.I_HOLD_VAR, hold_off),
                         (K.I_NOISE_GAIN, gain_off), (K.I_JOINTS, body.joints)):
        ipar[field] = value
    fpar = np.zeros(K.F_SIZE)
    fpar[K.F_GAIN] = o.tracking_gain
    fpar[K.F_TRACK_MAX] = math.radians(o.tracking_max_deg)
    fpar[K.F_CTX_GAIN] = o.context_gain
    fpar[K.F_JITTER] = o.timing_jitter_s
    fpar[K.F_LOG_FLOOR] = math.log(o.outlier_probability) if o.tolerance else K.NEG
    fpar[K.F_OUT_FRAC] = frac
    fpar[K.F_ONSET] = o.onset_rate_hz
    fpar[K.F_RO] = o.rest_leave_rate_hz
    fpar[K.F_OR] = o.rest_enter_rate_hz
    fpar[K.F_AO] = o.after_rate_hz
    fpar[K.F_AFTER_SPEED] = math.radians(o.after_speed_deg_s)
    fpar[K.F_BEAM] = o.beam
    fpar[K.F_LOG_EARLY] = math.log(o.early_onset_factor) if o.early_onset_factor > 0 else K.NEG
    fpar[K.F_REST_HOLD] = o.rest_hold_s
    fpar[K.F_NOISE_FIXED] = -1.0 if o.noise_deg is None else math.radians(o.noise_deg) ** 2
    fpar[K.F_TOLERANCE] = 1.0 if o.tolerance else 0.0
    fpar[K.F_JOINT] = 1.0 if o.joint else 0.0
    fpar[K.F_REST] = 1.0 if o.rest else 0.0
    fpar[K.F_CTX_STEP] = math.radians(CONTEXT_STEP_DEG)
    fpar[K.F_RATE_HOP] = RATE_HOP
    fpar[K.F_MIX_MIN] = MIXING_MIN_PROBABILITY
    fpar[K.F_NOISE_TIME] = NOISE_TIME_S
    fpar[K.F_NOISE_MAX_VAR] = math.radians(NOISE_MAX_DEG) ** 2
    fpar[K.F_STILL_SPEED] = math.radians(o.still_speed_deg_s)
    fpar[K.F_STILL_SIGMAS] = o.still_sigmas
    fpar[K.F_DELAY] = o.response_delay_s
    fpar[K.F_SETTLE] = o.settle_rate_hz
    fpar[K.F_RETURN_TIME] = o.return_time_s
    fpar[K.F_RATE_MARGIN] = math.log(1.0 + o.duration_limit)
    layout = K.state_layout(ipar, o.joint)
    lay = np.array([layout[n] for n in ("rest", "after", "after_t", "after_level", "after_pose", "hist", "ctx",
                                        "tracks", "dofstats", "prev", "returning", "scratch")], dtype=np.int64)
    return PackedFilter(model, fpar, ipar, fdat.array(), layout, lay, np.asarray(columns, dtype=np.intp),
                        np.asarray(primitives, dtype=np.intp))


class FrameResult(NamedTuple):
    """One frame's results (views of the stream's output buffer: copy them to keep them)."""

    probability: np.ndarray  # (k,)
    log_likelihood_ratio: np.ndarray  # (k,)
    decision: np.ndarray  # (k,) bool
    phase: np.ndarray  # (k,)
    duration: np.ndarray  # (k,) s, NaN below the mixing threshold
    mixing: np.ndarray  # (k, S), NaN below the mixing threshold


class TrackingStream:
    """One stream's filter state (one buffer pair per filter) and its last frame's output."""

    __slots__ = ("sf", "si", "owner", "out", "decision", "row", "flag")

    def __init__(self, filters: Sequence[PackedFilter], owner: int) -> None:
        self.owner = owner
        self.row: FrameResult | None = None  # push()'s views of out[0], made once (the buffer is reused)
        self.flag: np.ndarray | None = None  # the decision column of out[0]
        self.sf = [np.zeros(f.layout["size"]) for f in filters]
        self.si = [np.zeros(1, dtype=np.int64) for _ in filters]
        self.out = [np.zeros(len(f.primitives) * (K.OUT_FIXED + int(f.ipar[K.I_SMAX]))) for f in filters]
        self.decision = np.zeros(sum(len(f.primitives) for f in filters), dtype=bool)
        self.reset(filters)

    def adopt(self, sf: list[np.ndarray], si: list[np.ndarray], out: list[np.ndarray]) -> None:
        """Keep the state in these arrays from now on (e.g. views into one buffer that compiled
        code steps), with the values it has: each the size and dtype of the one it replaces."""
        for new, old in zip((*sf, *si, *out), (*self.sf, *self.si, *self.out)):
            if new.shape != old.shape or new.dtype != old.dtype:
                raise ValueError(f"a {old.dtype} state array of shape {old.shape} cannot move to {new.dtype} {new.shape}")
            new[...] = old
        self.sf, self.si, self.out = list(sf), list(si), list(out)
        self.row = self.flag = None  # push() makes its views of the new output again

    def reset(self, filters: Sequence[PackedFilter]) -> None:
        for f, sf, si in zip(filters, self.sf, self.si):
            sf[:] = 0.0
            si[:] = 0
            ng = int(f.ipar[K.I_G])
            rest = f.layout["rest"]
            sf[rest: rest + ng * REST_SLOTS] = K.NEG
            # At the start of a stream: other motion, or rest that counts as held, equally likely.
            for gi in range(ng):
                sf[rest + gi * REST_SLOTS + REST_SLOTS - 1] = -math.log(ng + 1)
            sf[K.S_OTHER] = -math.log(ng + 1)
            after = f.layout["after"]
            sf[after: after + len(f.model.prims)] = K.NEG
            sf[f.layout["returning"]: f.layout["returning"] + ng] = K.NEG

    @property
    def frames(self) -> int:
        return int(self.sf[0][K.S_FRAMES])


class TrackingRecognizer:
    """Forward filter over rest, other motion and mixing-point tracks (docs/recognition.md)."""

    model = "tracking"

    def __init__(self, primitives: Sequence[Primitive], **options: Any) -> None:
        if not primitives:
            raise ValueError("a recognizer needs at least one primitive")
        self.options = TrackingOptions.from_kwargs(options)
        self.primitives = tuple(p.name for p in primitives)
        if len(set(self.primitives)) != len(self.primitives):
            raise ValueError(f"primitive names must be unique, got {self.primitives}")
        if self.options.bias and len(self.options.bias) != len(primitives):
            raise ValueError(f"bias needs one value per primitive ({len(primitives)}), got {len(self.options.bias)}")
        # One filter for the vocabulary; one per primitive when decided alone (argmax off) or when it
        # sees only its own DOFs (whole_body off: the states of one filter must all score the same
        # columns, or a primitive would lose to a rest that also scores the other arm).
        shared_filter = self.options.argmax and self.options.whole_body
        groups = [list(range(len(primitives)))] if shared_filter else [[i] for i in range(len(primitives))]
        models = []
        for members in groups:
            opts = self.options
            if self.options.bias:
                opts = _replace(opts, bias=tuple(self.options.bias[i] for i in members))
            models.append(StaticModel.build([primitives[i] for i in members], opts))
        names: dict[str, None] = {}
        for m in models:
            for d in m.body.inputs:
                names.setdefault(d)
        self.dof_names = tuple(names)
        index = {d: i for i, d in enumerate(self.dof_names)}
        self.filters = [pack(m, [index[d] for d in m.body.inputs], members)
                        for m, members in zip(models, groups)]
        self.adverb_count = max(f.model.prims[0].templates.grid_adverbs.shape[1] for f in self.filters)
        self._smax = [int(f.ipar[K.I_SMAX]) for f in self.filters]
        self._k = len(self.primitives)
        self._width = K.OUT_FIXED + self._smax[0]
        # push() calls the kernel directly when one filter sees the frame's columns as they come
        self._fast = None
        self._identity = (len(self.filters) == 1 and np.array_equal(self.filters[0].columns, np.arange(len(self.dof_names)))
                          and all(v is None for v in self.filters[0].model.body.views))
        if self._identity and self.options.argmax and self.options.whole_body:
            self._fast = self.filters[0]

    @property
    def one_step_filter(self) -> PackedFilter | None:
        """The filter :meth:`push` steps directly (one filter over the frame's columns as they come,
        deciding by argmax), for callers that run the kernel's step themselves; else None."""
        return self._fast

    # ------------------------------------------------------------------ streams
    def new_stream(self) -> TrackingStream:
        return TrackingStream(self.filters, id(self))

    def reset(self, state: TrackingStream) -> None:
        self._check(state)
        state.reset(self.filters)

    def _check(self, state: Any) -> None:
        if not isinstance(state, TrackingStream) or state.owner != id(self):
            raise ValueError("stream state belongs to another recognizer (make it with this one's new_stream())")

    # ------------------------------------------------------------------ frames
    def batch(self, frames: np.ndarray, times: np.ndarray, state: TrackingStream | None = None):
        from shared.recognition.recognizer import RecognizerOutput, check_frames

        arr, t = check_frames(frames, times, len(self.dof_names), self.dof_names)
        state = self.new_stream() if state is None else state
        self._check(state)
        n, k = arr.shape[0], len(self.primitives)
        out = RecognizerOutput(np.zeros((n, k)), np.zeros((n, k), dtype=bool), np.zeros((n, k)), np.zeros((n, k)),
                               mixing=np.full((n, k, self.adverb_count), np.nan), duration=np.full((n, k), np.nan),
                               hypotheses=np.zeros(n, dtype=np.int64))
        for f, sf, si, smax in zip(self.filters, state.sf, state.si, self._smax):
            if n and sf[K.S_HAVE_PREV] > 0.5 and t[0] < sf[K.S_T_PREV]:
                from shared.recognition.classifier import RecognitionInputError

                raise RecognitionInputError(f"times must not go back: frame 0 at {t[0]} s, the stream is at "
                                            f"{sf[K.S_T_PREV]} s")
            cols = arr if self._identity else np.ascontiguousarray(f.model.body.frame_columns(arr[:, f.columns]))
            width = K.OUT_FIXED + smax
            res = np.empty((n, len(f.primitives) * width))
            counts = np.zeros(n, dtype=np.int64)
            K.run(f.fpar, f.ipar, f.fdat, sf, si, f.lay, cols, t, res, counts)
            res = res.reshape(n, len(f.primitives), width)
            p = f.primitives
            out.probability[:, p] = res[:, :, K.O_PROB]
            out.log_likelihood_ratio[:, p] = res[:, :, K.O_LLR]
            out.phase[:, p] = res[:, :, K.O_PHASE]
            out.duration[:, p] = res[:, :, K.O_DURATION]
            out.mixing[:, p, :smax] = res[:, :, K.OUT_FIXED:]
            if self.options.argmax and self.options.whole_body:
                out.decision[:, p] = res[:, :, K.O_DECISION] > 0.5
            else:
                logit = math.log(self.options.threshold / (1.0 - self.options.threshold)) if self.options.threshold > 0 \
                    else -math.inf
                bias = np.asarray(self.options.bias)[p] if self.options.bias else 0.0
                out.decision[:, p] = res[:, :, K.O_LLR] + bias > logit
            out.hypotheses += counts
        if self.options.argmax and not self.options.whole_body:
            # filters of their own: the most probable of the primitives above the threshold
            best = np.argmax(np.where(out.decision, out.probability, -1.0), axis=1)
            any_yes = out.decision.any(axis=1)
            out.decision[:] = False
            out.decision[np.flatnonzero(any_yes), best[any_yes]] = True
        return out

    def push(self, state: TrackingStream, frame: np.ndarray, time: float) -> FrameResult:
        """One frame (len(dof_names),) rad at ``time`` s, incrementally: the same results as ``batch``
        (tested), as views of the stream's output buffer (valid until the next push)."""
        if self._fast is not None and state.owner == id(self):
            f = self._fast
            try:
                status = K.step(f.fpar, f.ipar, f.fdat, state.sf[0], state.si[0], f.lay, frame, time, state.out[0])
            except TypeError:  # not a contiguous float64 vector of the right type: the checked path
                status = None
            if status is not None and status != 0:
                self.raise_status(status, frame, time, state)
            if status == 0:
                row = state.row
                if row is None:
                    o = state.out[0].reshape(self._k, self._width)
                    state.flag = o[:, K.O_DECISION]
                    row = state.row = FrameResult(o[:, K.O_PROB], o[:, K.O_LLR], state.decision, o[:, K.O_PHASE],
                                                  o[:, K.O_DURATION], o[:, K.OUT_FIXED:])
                np.greater(state.flag, 0.5, out=state.decision)
                return row
        return self._push_checked(state, frame, time)

    def raise_status(self, status: int, frame: np.ndarray, time: float, state: TrackingStream) -> None:
        """The RecognitionInputError of a kernel step's error status (see tracking_kernels.step)."""
        from shared.recognition.classifier import RecognitionInputError

        if status == -2:
            raise RecognitionInputError(f"frame must have shape ({len(self.dof_names)},) for the DOFs "
                                        f"{list(self.dof_names)[:4]}…, got {np.shape(frame)}")
        if status == -1:
            raise RecognitionInputError(f"time {time} is not finite or earlier than the stream's last frame "
                                        f"({state.sf[0][K.S_T_PREV]} s)")
        d = -3 - status
        raise RecognitionInputError(f"frame has a non-finite value ({frame[d]}) in column {d} ({self.dof_names[d]})")

    def _push_checked(self, state: TrackingStream, frame: np.ndarray, time: float) -> FrameResult:
        out = self.batch(np.asarray(frame, dtype=np.float64).reshape(1, -1), np.array([float(time)]), state)
        return FrameResult(out.probability[0], out.log_likelihood_ratio[0], out.decision[0], out.phase[0],
                           out.duration[0], out.mixing[0])


def _replace(options: TrackingOptions, **changes) -> TrackingOptions:
    import dataclasses

    return dataclasses.replace(options, **changes)
