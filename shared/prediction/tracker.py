"""Online prediction over joint streams: when a primitive is recognized on a stream and its DOFs
start moving, follow the movement frame by frame with :class:`~shared.prediction.model.MovementModel`
and say where it is going. No bus code here (the service ``services/predictor`` is wiring).

Per stream and primitive a *track* goes idle → tracking → cooldown → idle:

* **start** — on a frame where the primitive's DOFs moved more than ``move_threshold_deg`` over the
  last ``lookback_s`` while the classifier's latest decision for it (at most
  ``recognition_window_s`` old) is yes, from a posture near the primitive's start posture (every
  exemplar starts at its precondition posture, §IV-B; so a return to the guard, which the
  classifier also accepts, does not start a track). The fit window starts ``pre_s`` before the
  onset, so the rest posture before the start is in it. First fit: a coarse search, then Levenberg–Marquardt.
* **update** — every further frame: a few LM steps warm-started from the previous frame's fit
  (searched again from the coarse grid while its RMS residual is over ``restart_rms_deg``, at most
  every ``restart_every_s`` and ``max_restarts`` times), then a :class:`~shared.messages.Prediction` with the fitted adverbs, phase, start and duration,
  the rest of the trajectory at ``future_samples`` times up to the predicted end, and the effector's
  end position by forward kinematics (the stream's newest posture outside the primitive's DOFs).
* **end** — once a frame is ``settle_s`` past the predicted end: a final fit over the frames up to
  then, published with ``final=True``; or the track is *dropped* (nothing more published) when its
  RMS residual exceeds ``max_rms_deg``, its movement runs longer than ``max_track_s``, or the fit
  still puts its start in the future ``max_wait_s`` after the onset (a twitch at the start
  posture; nothing is published while the fit says the movement has not begun).
* **cooldown** — no new track for that primitive until its DOFs are back near its start posture
  (the return to the guard after a strike moves the same DOFs and would otherwise look like a
  new movement; a human boxer never stands still, so stillness is not the test).

The predicted end position is forward kinematics of the predicted end angles with the stream's
newest posture outside the primitive's DOFs — or, for a primitive fitted on another body whose
exemplars' adverbs disagree with that (:attr:`MovementModel.end_from_adverbs`, the human punch),
its fitted target adverbs.

A recognizer that estimates mixing parameters can pass them with its result
(:meth:`Predictor.on_recognition` ``mixing=``): they join the first fit's search as a candidate.

Usage::

    predictor = Predictor({"jab": MovementModel(jab, robot=robot, rest=q_guard)}, robot=robot)
    predictor.on_recognition("robot", "ares", "jab", stamp, decision=True, phase=0.1)
    for message in predictor.on_frame("robot", "ares", seq, stamp, q132):   # q in shared.ares.DOF_NAMES order
        publish(message)
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from shared import ares
from shared.messages import Prediction
from shared.prediction.model import MovementFit, MovementModel, PredictionError

IDLE, TRACKING, COOLDOWN = "idle", "tracking", "cooldown"


@dataclass(frozen=True)
class TrackSettings:
    move_threshold_deg: float = 1.0  # a DOF moving this much over lookback_s starts (or continues) a movement
    lookback_s: float = 0.05
    pre_s: float = 0.12  # frames this long before the onset are in the fit (the rest before the start)
    recognition_window_s: float = 0.15  # a yes decision at most this old (stream time) lets a track start
    settle_s: float = 0.02  # the final fit waits this long past the predicted end
    max_rms_deg: float = 4.0  # a track fitting worse than this is dropped
    max_track_s: float = 3.5  # a movement longer than this (from its fitted start) is dropped
    max_wait_s: float = 1.0  # a track whose movement has not begun this long after its onset is dropped
    restart_rms_deg: float = 1.0  # a fit worse than this is searched again from the coarse grid …
    restart_every_s: float = 0.1  # … at most this often (stream time) …
    max_restarts: int = 3  # … and this many times per movement (each costs a coarse search, ~3 ms)
    future_samples: int = 8  # predicted times from the newest frame to the predicted end (inclusive)
    buffer_s: float = 4.0  # frames kept per stream (≥ max_track_s + pre_s)
    max_buffer_frames: int = 8192
    cost_window: int = 2000  # update costs kept for the percentiles

    def __post_init__(self) -> None:
        if self.future_samples < 1:
            raise ValueError("future_samples must be ≥ 1")
        if self.buffer_s < self.max_track_s + self.pre_s:
            raise ValueError("buffer_s must cover max_track_s + pre_s")
        for name in ("move_threshold_deg", "lookback_s", "max_rms_deg", "max_track_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")


class FrameBuffer:
    """The newest frames of one stream (times and the predictor's DOF columns), time-ordered."""

    def __init__(self, columns: int, capacity: int) -> None:
        self.times = np.empty(capacity)
        self.values = np.empty((capacity, columns))
        self.n = 0

    def append(self, t: float, row: np.ndarray, keep_s: float) -> None:
        if self.n == self.times.shape[0]:  # full: keep the newest half (and nothing older than keep_s)
            first = max(self.n // 2, int(np.searchsorted(self.times[:self.n], t - keep_s)))
            kept = self.n - first
            self.times[:kept] = self.times[first:self.n]
            self.values[:kept] = self.values[first:self.n]
            self.n = kept
        self.times[self.n] = t
        self.values[self.n] = row
        self.n += 1

    def clear(self) -> None:
        self.n = 0

    def at_or_before(self, t: float) -> int:
        """Index of the newest frame with time ≤ t (-1 if none)."""
        return int(np.searchsorted(self.times[:self.n], t, side="right")) - 1

    def first_from(self, t: float) -> int:
        return int(np.searchsorted(self.times[:self.n], t, side="left"))


@dataclass
class Track:
    """One primitive's movement on one stream."""

    state: str = IDLE
    onset: float = 0.0
    window_start: float = 0.0
    fit: MovementFit | None = None
    movement: int = 0
    last_yes: float = -math.inf  # stamp of the newest "yes" decision for this primitive
    mixing: np.ndarray | None = None  # a recognizer's mixing estimate, if it gave one
    restarted: float = -math.inf  # stamp of the last restart of the fit from the coarse search
    restarts: int = 0


@dataclass
class StreamRecord:
    buffer: FrameBuffer
    last_q: np.ndarray
    last_stamp: float = -math.inf
    tracks: dict[str, Track] = field(default_factory=dict)


@dataclass(frozen=True)
class _Plan:
    """Where one primitive's DOFs sit among the predictor's buffered columns and in Ares's 132."""

    model: MovementModel
    columns: np.ndarray  # into the buffered columns
    full: np.ndarray  # into shared.ares.DOF_NAMES
    effector: str | None
    dof_list: list[str]


class Predictor:
    """Tracks every (stream, primitive) pair; see the module docstring. Single-threaded."""

    def __init__(self, models: Mapping[str, MovementModel], *, robot=None, settings: TrackSettings = TrackSettings(),
                 max_streams: int = 64) -> None:
        if not models:
            raise ValueError("a predictor needs at least one primitive model")
        self.settings = settings
        self.robot = robot  # forward kinematics of the end position (None: not predicted)
        self.max_streams = max_streams
        names: dict[str, None] = {}
        for m in models.values():
            for d in m.dofs:
                names.setdefault(d)
        self.columns = tuple(names)
        col = {d: i for i, d in enumerate(self.columns)}
        full = {d: i for i, d in enumerate(ares.DOF_NAMES)}
        unknown = [d for d in self.columns if d not in full]
        if unknown:
            raise ValueError(f"primitive DOFs {unknown[:5]} are not Ares DOFs")
        self._full_columns = np.array([full[d] for d in self.columns], dtype=np.intp)
        self._plans = {name: _Plan(m, np.array([col[d] for d in m.dofs], dtype=np.intp),
                                   np.array([full[d] for d in m.dofs], dtype=np.intp), m.primitive.effector,
                                   list(m.dofs))
                       for name, m in models.items()}
        n = settings.future_samples
        self._fractions = np.arange(1, n + 1) / n  # of the way from the newest frame to the predicted end
        self.streams: dict[tuple[str, str], StreamRecord] = {}
        # Cost of each update (fit, trajectory, forward kinematics, message): wall and this thread's CPU time.
        self.update_costs_us: deque[float] = deque(maxlen=settings.cost_window)
        self.update_cpu_us: deque[float] = deque(maxlen=settings.cost_window)
        self.counters = {"tracks_started": 0, "tracks_dropped": 0, "finals": 0, "predictions": 0, "fit_errors": 0,
                         "restarts": 0, "streams_refused": 0, "time_backwards": 0}
        self._threshold = math.radians(settings.move_threshold_deg)
        self._max_rms = math.radians(settings.max_rms_deg)
        self._restart_rms = math.radians(settings.restart_rms_deg)

    @property
    def primitives(self) -> tuple[str, ...]:
        return tuple(self._plans)

    # ------------------------------------------------------------------ inputs
    def on_recognition(self, source: str, stream: str, primitive: str, stamp: float, decision: bool,
                       phase: float | None = None, mixing: np.ndarray | None = None) -> None:
        """The classifier's result for one frame (RecognitionResult fields); unknown primitives are ignored."""
        if primitive not in self._plans or not decision:
            return
        record = self.streams.get((source, stream))
        if record is None:
            record = self._new_stream(source, stream)
            if record is None:
                return
        track = record.tracks[primitive]
        track.last_yes = max(track.last_yes, float(stamp))
        if mixing is not None:
            track.mixing = np.asarray(mixing, dtype=np.float64)

    def on_frame(self, source: str, stream: str, seq: int, stamp: float, q: np.ndarray) -> list[Prediction]:
        """One joint frame (132 angles in Ares order): the predictions it leads to (may be none).
        Raises PredictionError (and keeps everything) for a frame that is not 132 finite angles."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (ares.DOF_COUNT,) or not math.isfinite(q.sum()) or not math.isfinite(stamp):
            raise PredictionError(f"{source}/{stream} seq {seq}: need {ares.DOF_COUNT} finite angles and a finite "
                                  f"stamp, got shape {q.shape}, stamp {stamp}")
        record = self.streams.get((source, stream))
        if record is None:
            record = self._new_stream(source, stream)
            if record is None:
                return []
        stamp = float(stamp)
        if stamp < record.last_stamp:  # a replay restarted: nothing before now belongs to it
            self.counters["time_backwards"] += 1
            record.buffer.clear()
            for track in record.tracks.values():
                track.state, track.fit, track.last_yes = IDLE, None, -math.inf
        record.last_stamp = stamp
        record.last_q = q
        record.buffer.append(stamp, q[self._full_columns], self.settings.buffer_s)
        out: list[Prediction] = []
        for name, plan in self._plans.items():
            track = record.tracks[name]
            if track.state == IDLE:
                if (stamp - track.last_yes <= self.settings.recognition_window_s and self._moving(record, plan, stamp)
                        and self._from_start_posture(record, plan, stamp)):
                    message = self._start(source, stream, record, plan, track, seq, stamp)
                    if message is not None:
                        out.append(message)
            elif track.state == TRACKING:
                message = self._update(source, stream, record, plan, track, seq, stamp)
                if message is not None:
                    out.append(message)
            elif plan.model.starts_near(record.buffer.values[record.buffer.n - 1, plan.columns]):
                track.state = IDLE  # cooldown ends back at the start posture (a human never stands quite still)
        return out

    # ------------------------------------------------------------------ track steps
    def _new_stream(self, source: str, stream: str) -> StreamRecord | None:
        if len(self.streams) >= self.max_streams:
            self.counters["streams_refused"] += 1
            return None
        st = self.settings
        record = StreamRecord(FrameBuffer(len(self.columns), st.max_buffer_frames), np.zeros(ares.DOF_COUNT))
        record.tracks = {name: Track() for name in self._plans}
        self.streams[(source, stream)] = record
        return record

    def forget(self, source: str, stream: str) -> None:
        self.streams.pop((source, stream), None)

    def _moving(self, record: StreamRecord, plan: _Plan, stamp: float) -> bool:
        buf = record.buffer
        k = buf.at_or_before(stamp - self.settings.lookback_s)
        if k < 0:
            return False
        now = buf.values[buf.n - 1, plan.columns]
        then = buf.values[k, plan.columns]
        return float(np.max(np.abs(now - then))) > self._threshold

    def _from_start_posture(self, record: StreamRecord, plan: _Plan, stamp: float) -> bool:
        """The posture before the motion began (pre_s + lookback_s ago) is the primitive's start posture."""
        buf = record.buffer
        k = buf.at_or_before(stamp - self.settings.lookback_s - self.settings.pre_s)
        return k >= 0 and plan.model.starts_near(buf.values[k, plan.columns])

    def _window(self, record: StreamRecord, plan: _Plan, start: float, stop: float) -> tuple[np.ndarray, np.ndarray]:
        buf = record.buffer
        a = buf.first_from(start)
        b = buf.at_or_before(stop) + 1
        return buf.times[a:b], buf.values[a:b][:, plan.columns]

    def _start(self, source, stream, record, plan, track, seq, stamp) -> Prediction | None:
        st = self.settings
        t0 = (time.perf_counter(), time.thread_time())
        track.onset = stamp - st.lookback_s
        track.window_start = track.onset - st.pre_s
        times, frames = self._window(record, plan, track.window_start, stamp)
        if times.shape[0] < 3:
            return None
        try:
            track.fit = plan.model.initial_fit(times, frames, onset=track.onset, seed=track.mixing)
        except PredictionError:
            self.counters["fit_errors"] += 1
            return None
        track.state = TRACKING
        track.restarted, track.restarts = stamp, 0
        track.movement += 1
        self.counters["tracks_started"] += 1
        if track.fit.start >= stamp - 1e-9:
            return None  # the fit says the movement has not begun yet (see _update)
        try:
            return self._emit(source, stream, record, plan, track, seq, stamp, t0, final=False)
        except PredictionError:
            self.counters["fit_errors"] += 1
            return self._drop(track)

    def _update(self, source, stream, record, plan, track, seq, stamp) -> Prediction | None:
        st = self.settings
        t0 = (time.perf_counter(), time.thread_time())
        fit = track.fit
        final = stamp >= fit.end_time + st.settle_s
        stop = min(stamp, fit.end_time + st.settle_s) if final else stamp
        times, frames = self._window(record, plan, track.window_start, stop)
        try:
            fit = plan.model.refine(times, frames, fit, iterations=None if not final else plan.model.settings.init_iterations)
        except PredictionError:
            self.counters["fit_errors"] += 1
            return self._drop(track)
        if (fit.rms_rad > self._restart_rms and stamp - track.restarted >= st.restart_every_s
                and track.restarts < st.max_restarts):
            # The warm start may sit in a wrong valley (seen: an elbow strike's height 7 cm off,
            # 3° RMS): search again from the coarse grid, the current fit among the candidates.
            track.restarted = stamp
            track.restarts += 1
            try:
                again = plan.model.initial_fit(times, frames, onset=track.onset, seed=track.mixing, current=fit)
            except PredictionError:
                again = fit
            if again.rms_rad < fit.rms_rad:
                fit = again
                self.counters["restarts"] += 1
        track.fit = fit
        if fit.rms_rad > self._max_rms or stamp - fit.start > st.max_track_s:
            return self._drop(track)
        if fit.start >= stamp - 1e-9:  # the fit says the movement has not begun: a small twitch at the start
            if stamp - track.onset > st.max_wait_s:
                return self._drop(track)
            # slide the window with it, so that waiting costs no more than a few frames at rest
            track.window_start = max(track.window_start, stamp - st.pre_s)
            return None
        if final and stamp < fit.end_time + st.settle_s:
            final = False  # the refit moved the end later: keep following
        try:
            message = self._emit(source, stream, record, plan, track, seq, stamp, t0, final=final)
        except PredictionError:
            self.counters["fit_errors"] += 1
            return self._drop(track)
        if final:
            track.state = COOLDOWN
            self.counters["finals"] += 1
        return message

    def _drop(self, track: Track) -> None:
        track.state = COOLDOWN
        track.fit = None
        self.counters["tracks_dropped"] += 1
        return None

    def _emit(self, source, stream, record, plan, track, seq, stamp, t0: tuple[float, float], final: bool) -> Prediction:
        fit = track.fit
        end = fit.end_time
        times = stamp + (end - stamp) * self._fractions if end > stamp and not final else np.array([end])
        positions = plan.model.angles(fit, times)
        end_position = None
        if plan.model.end_from_adverbs:  # fitted on another body: its target adverbs say where it ends
            end_position = fit.params
        elif self.robot is not None and plan.effector is not None:
            q = record.last_q.copy()
            q[plan.full] = positions[-1]
            end_position = self.robot.site_position(plan.effector, q)
        # Every number is checked here once (one sum per array), so the message can skip pydantic's
        # per-field validation (~20 µs of the update); its consumers validate what they receive.
        numbers = (fit.params.sum() + positions.sum() + times.sum() + fit.rms_rad + fit.start + fit.duration
                   + (0.0 if end_position is None else float(np.sum(end_position))))
        if not math.isfinite(numbers):
            raise PredictionError(f"{source}/{stream} {plan.model.name}: non-finite fit, not published")
        message = Prediction.model_construct(
            source=source, stream=stream, primitive=plan.model.name, seq=int(seq), stamp=stamp,
            params=fit.params.tolist(), phase=fit.phase(stamp), residual_rad=fit.rms_rad, dofs=list(plan.dof_list),
            times=times.tolist(), positions=positions.tolist(), start_time=fit.start, duration_s=fit.duration,
            effector=plan.effector, end_position=None if end_position is None else np.asarray(end_position).tolist(),
            frames=fit.frames, movement=track.movement, final=final)
        self.counters["predictions"] += 1
        self.update_costs_us.append((time.perf_counter() - t0[0]) * 1e6)
        self.update_cpu_us.append((time.thread_time() - t0[1]) * 1e6)
        return message

    def cost_percentiles(self) -> dict[str, float]:
        """Update cost (fit + trajectory + FK + message) in µs over the last ``cost_window`` updates:
        wall time p50/p99/max and CPU time p50 (the wall figures include waiting for a core)."""
        if not self.update_costs_us:
            return {}
        a = np.fromiter(self.update_costs_us, dtype=np.float64)
        c = np.fromiter(self.update_cpu_us, dtype=np.float64)
        return {"update_us_p50": float(np.median(a)), "update_us_p99": float(np.percentile(a, 99)),
                "update_us_max": float(a.max()), "update_cpu_us_p50": float(np.median(c))}
