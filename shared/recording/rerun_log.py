"""The recorder's Rerun side: what each message becomes in Rerun, the default blueprint, a thread.

Entity paths (``{src}/{stream}`` is ``robot/ares`` or ``mocap/<name>``):

| path | what |
|---|---|
| ``/world/{src}/{stream}/{boxes,capsules,ellipsoids}`` | the Ares geoms posed from that stream's joint_states; mocap streams stand beside the robot |
| ``/joints/{src}/{stream}/{primitive}`` | time series of the DOFs that primitive uses (one line per DOF) |
| ``/recognition/{src}/{stream}/{primitive}`` | P(C\\|X) in [0, 1]; one plot per stream, one line per primitive: from the stream's RecognitionBatch, or from RecognitionResult for a stream with no batch seen (never both) |
| ``/recognition/{src}/{stream}/threshold`` | the decision threshold, drawn in that plot |
| ``/world/{src}/{stream}/prediction/{primitive}`` | the effector's predicted path (from Prediction messages) |
| ``/world/{src}/{stream}/prediction/{primitive}/end`` | the effector's predicted end position (a point; larger once final) |
| ``/world/{src}/{stream}/observed/{primitive}`` | the effector's observed path since the predicted movement began |
| ``/log/events/{robot}``, ``/log/decisions/…``, ``/log/errors``, ``/log/services``, ``/log/raw`` | text logs |

Timelines: ``wall_time`` on everything (the sample's Zenoh timestamp, ≈ when it was published; a
RecognitionBatch's earlier frames a little before it, see :meth:`RerunLogger.log_recognition_batch`),
the one timeline robot and mocap figures share and the blueprint selects; besides it ``sim_time``
for the robot's messages (their sim clock) and ``source_time`` for mocap streams (the file's clock).

Usage::

    logger = RerunLogger(rec, primitives=load_primitive_dofs("models/primitives"))
    logger.log(decoded, log_ns)
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from shared import limits
from shared.codec import JointCommand, JointState
from shared.messages import (ControllerEvent, DecisionEvent, ErrorReport, Prediction, RecognitionBatch,
                             RecognitionResult)
from shared.recording.figures import FigurePlaces, resolve
from shared.recording.records import LivelinessRecord
from shared.recording.topics import Decoded, RAW_PREFIX

log = logging.getLogger(__name__)
APP_ID = "ares"
MAX_SERIES = 16 * limits.MAX_RERUN_STREAMS  # scalar plots (stream x primitive); more are not drawn
#: The timeline every entity is on (robot, mocap, recognition, logs): the blueprint selects it.
TIMELINE = "wall_time"
#: Plots show the last this many seconds up to the time cursor ...
PLOT_WINDOW_S = 20.0
#: ... and this many seconds after it, always empty: the legend sits there, over no data.
LEGEND_ROOM_S = 5.0
#: One colour per primitive, the same in every stream's plot; other names get the palette in turn.
PRIMITIVE_COLORS = {"jab": (230, 75, 60), "hook": (60, 130, 230), "elbow": (70, 190, 90),
                    "shield": (175, 100, 220), "uppercut": (240, 165, 30)}
PALETTE = ((0, 190, 200), (220, 90, 170), (150, 150, 60), (120, 120, 255))
THRESHOLD_COLOR = (170, 170, 170)
#: Ares faces +x with its left towards +y (mocap figures stand there): the camera looks from the
#: robot's front-right at a point between the robot and the first mocap figure, framing both whole.
EYE_POSITION = (2.5, -1.9, 1.5)
EYE_TARGET = (0.0, 0.6, 0.92)


def load_primitive_info(directory: str | Path) -> dict[str, tuple[list[str], str | None]]:
    """``{primitive name: (its DOFs, its effector site)}`` for every primitive file in a directory."""
    from shared.primitive import Primitive, PrimitiveFileError

    out: dict[str, tuple[list[str], str | None]] = {}
    for path in sorted(Path(directory).glob("*.json")):
        try:
            prim = Primitive.load(path)
        except (PrimitiveFileError, ValueError) as exc:
            log.debug("not a primitive file, no joint plot: %s (%s)", path, exc)
            continue
        out[prim.name] = (list(prim.dofs), prim.effector)
    return out


def load_primitive_dofs(directory: str | Path) -> dict[str, list[str]]:
    """``{primitive name: its DOFs}`` for every primitive file in a directory (others skipped)."""
    return {name: dofs for name, (dofs, _) in load_primitive_info(directory).items()}


def primitive_color(name: str, index: int) -> tuple[int, int, int]:
    return PRIMITIVE_COLORS.get(name, PALETTE[index % len(PALETTE)])


def _window() -> dict:
    """A plot's time window: data from PLOT_WINDOW_S before the cursor up to it, and an x axis that
    runs LEGEND_ROOM_S past it, so the legend in the right corner never covers a line."""
    cursor = rrb.TimeRangeBoundary.cursor_relative
    return dict(time_ranges=rrb.VisibleTimeRange(TIMELINE, start=cursor(seconds=-PLOT_WINDOW_S), end=cursor()),
                axis_x=rrb.TimeAxis(view_range=rr.TimeRange(start=cursor(seconds=-PLOT_WINDOW_S),
                                                            end=cursor(seconds=LEGEND_ROOM_S))),
                plot_legend=rrb.PlotLegend(corner="RightTop", visible=True))


def blueprint(streams: Sequence[tuple[str, str]], primitives: Sequence[str]) -> rrb.Blueprint:
    """The 3D view (robot and mocap figures) over the event log on the left; on the right, per
    stream, P(C|X) of every primitive with the threshold (0–1 axis), over tabs of joint plots."""
    lanes = [rrb.TimeSeriesView(origin=f"/recognition/{src}/{stream}", name=f"P(primitive | frames) · {src}/{stream}",
                                axis_y=rrb.ScalarAxis(range=(-0.03, 1.05), zoom_lock=True), **_window())
             for src, stream in streams]
    joints = [rrb.TimeSeriesView(origin=f"/joints/{src}/{stream}/{prim}", name=f"{prim} joints (rad) · {src}/{stream}",
                                 **_window())
              for src, stream in streams for prim in primitives]
    scene = rrb.Spatial3DView(origin="/world", name="Ares and mocap",
                              eye_controls=rrb.EyeControls3D(position=EYE_POSITION, look_target=EYE_TARGET,
                                                             eye_up=(0.0, 0.0, 1.0)))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene, rrb.TextLogView(origin="/log", name="events, decisions, errors"), row_shares=[3, 1]),
            rrb.Vertical(
                *lanes,
                rrb.Tabs(*joints, name="joints") if joints else rrb.TimeSeriesView(origin="/joints", name="joints"),
                row_shares=[2] * len(lanes) + [2],
            ),
            column_shares=[1, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )


def predicted_path(robot, q0: np.ndarray | None, dofs: Sequence[str], positions: Sequence[Sequence[float]],
                   effector: str) -> np.ndarray | None:
    """World positions (n, 3) of ``effector`` for each predicted row of ``dofs`` angles; DOFs the
    prediction leaves out keep their values in ``q0`` (the stream's last pose, zero if None).
    None when the rows do not match the DOFs or the model has no such site."""
    q0 = robot.zero() if q0 is None else q0
    index = {n: i for i, n in enumerate(robot.dof_names)}
    src = np.array([k for k, d in enumerate(dofs) if d in index], dtype=np.intp)
    dst = np.array([index[d] for d in dofs if d in index], dtype=np.intp)
    rows = np.asarray(positions, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != len(dofs):
        return None
    points = np.empty((len(rows), 3))
    for k, row in enumerate(rows):
        q = q0.copy()
        q[dst] = row[src]
        try:
            points[k] = robot.site_position(effector, q)
        except KeyError:
            return None
    return points


PREDICTED_COLOR = (255, 150, 0)
OBSERVED_COLOR = (40, 160, 255)


def log_predicted_path(rec: rr.RecordingStream, path: str, points: np.ndarray) -> None:
    rec.log(path, rr.LineStrips3D([points], radii=0.006, colors=[PREDICTED_COLOR]))


def log_predicted_end(rec: rr.RecordingStream, path: str, point: Sequence[float], final: bool) -> None:
    rec.log(path, rr.Points3D([point], radii=0.03 if final else 0.02, colors=[PREDICTED_COLOR]))


def log_observed_path(rec: rr.RecordingStream, path: str, points: Sequence[np.ndarray]) -> None:
    rec.log(path, rr.LineStrips3D([np.asarray(points)], radii=0.004, colors=[OBSERVED_COLOR]))


class _Track:
    """What the logger keeps of one stream's predicted movement: to draw the observed path beside it."""

    __slots__ = ("movement", "start", "end", "effector", "points")

    def __init__(self, movement: int, start: float, end: float, effector: str) -> None:
        self.movement, self.start, self.end, self.effector = movement, start, end, effector
        self.points: list[np.ndarray] = []


class _Series:
    """Rows of one scalar entity waiting to go out in one ``send_columns`` call (one log call per
    row costs ~100 µs; a batch of 64 rows costs about the same as one row)."""

    __slots__ = ("timeline", "times", "walls", "rows", "since")

    def __init__(self, timeline: str) -> None:
        self.timeline = timeline
        self.times: list[float] = []
        self.walls: list[int] = []
        self.rows: list[np.ndarray] = []
        self.since = 0.0

    def add(self, t: float, wall_ns: int, values: np.ndarray) -> None:
        if not self.rows:
            self.since = time.monotonic()
        self.times.append(t)
        self.walls.append(wall_ns)
        self.rows.append(values)

    def add_block(self, times: np.ndarray, walls: np.ndarray, values: np.ndarray) -> None:
        """Rows ``values`` (t, m) at ``times`` (t,) of the series' timeline and ``walls`` (t,) ns."""
        if not self.rows:
            self.since = time.monotonic()
        self.times.extend(times.tolist())
        self.walls.extend(walls.tolist())
        self.rows.extend(values)

    def send(self, rec: rr.RecordingStream, path: str) -> None:
        if not self.rows:
            return
        lengths = [len(r) for r in self.rows]
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(self.timeline, duration=np.asarray(self.times)),
                     rr.TimeColumn("wall_time", timestamp=np.asarray(self.walls, dtype="datetime64[ns]"))],
            columns=rr.Scalars.columns(scalars=np.concatenate(self.rows)).partition(lengths),
        )
        self.times, self.walls, self.rows = [], [], []


class RerunLogger:
    """Turns decoded bus messages into Rerun entities on one recording stream (single-threaded).
    Scalar series are batched (``batch_rows`` rows or ``batch_seconds``, see :meth:`flush`).
    ``threshold`` is drawn in every stream's probability plot (None: not drawn)."""

    def __init__(self, rec: rr.RecordingStream, *, robot_id: str = "ares", primitives: Mapping[str, Sequence[str]] | None = None,
                 extra_dofs: Sequence[str] = (), robot_model: str | Path | None = None, robot_hz: float = 30.0,
                 batch_rows: int = 64, batch_seconds: float = 0.1, effectors: Mapping[str, str | None] | None = None,
                 prediction_hz: float = 10.0, threshold: float | None = 0.5) -> None:
        self.rec = rec
        self.effectors = {k: v for k, v in (effectors or {}).items() if v}
        self.prediction_period = 1.0 / prediction_hz if prediction_hz > 0 else 0.0
        self.threshold = threshold
        self._last_q: dict[str, np.ndarray] = {}
        self._last_prediction: limits.BoundedDict = limits.BoundedDict(MAX_SERIES)
        self.batch_rows = batch_rows
        self.batch_seconds = batch_seconds
        self._series: dict[str, _Series] = {}
        self.robot_id = robot_id
        self.primitives = {name: list(dofs) for name, dofs in (primitives or {}).items()}
        if extra_dofs:
            self.primitives["extra"] = list(extra_dofs)
        self.robot_period = 1.0 / robot_hz if robot_hz > 0 else 0.0
        self.geoms = None
        if robot_model is not None:
            from shared.recording.rerun_robot import RobotGeoms

            self.geoms = RobotGeoms.load(robot_model)
        self.streams: list[tuple[str, str]] = [("robot", robot_id)]
        self._last_pose: dict[str, float] = {}
        self._plot_index: limits.BoundedDict = limits.BoundedDict(limits.MAX_LAYOUTS)  # by joint layout
        self.skipped = 0  # messages of streams or series beyond the caps (recorded into MCAP only)
        self._warned_streams = False
        self._series_named: set[str] = set()
        self.places = FigurePlaces()
        self._placed: set[str] = set()
        self._threshold_at: dict[str, float] = {}
        self._batched: set[tuple[str, str]] = set()  # streams whose RecognitionBatch is drawn (bounded by _stream_known)
        self._batch_wall: dict[tuple[str, str], int] = {}  # each such stream's last batch's log time, ns
        self._tracks: limits.BoundedDict = limits.BoundedDict(MAX_SERIES)  # (stream base, primitive) -> movement predicted
        self.logged = 0
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log = {RecognitionResult: self.log_recognition, RecognitionBatch: self.log_recognition_batch,
                     ControllerEvent: self.log_controller_event,
                     DecisionEvent: self.log_decision, ErrorReport: self.log_error, LivelinessRecord: self.log_liveliness,
                     Prediction: self.log_prediction, JointState: self.log_joint_state}

    # ------------------------------------------------------------------ plumbing
    def _series_for(self, path: str, timeline: str) -> _Series | None:
        """The pending rows of a scalar entity (None past MAX_SERIES: names on the bus are untrusted,
        memory stays bounded); rows of another timeline already waiting go out first."""
        series = self._series.get(path)
        if series is None:
            if len(self._series) >= MAX_SERIES:
                self.skipped += 1
                return None
            series = self._series[path] = _Series(timeline)
        elif series.timeline != timeline:
            series.send(self.rec, path)
            series.timeline = timeline
        return series

    def _scalars(self, path: str, timeline: str, t: float, wall_ns: int, values: np.ndarray) -> None:
        series = self._series_for(path, timeline)
        if series is None:
            return
        series.add(t, wall_ns, values)
        if len(series.rows) >= self.batch_rows:
            series.send(self.rec, path)

    def _scalar_rows(self, path: str, timeline: str, times: np.ndarray, walls: np.ndarray, values: np.ndarray) -> None:
        """:meth:`_scalars` for a run of rows (a RecognitionBatch's frames) at once."""
        series = self._series_for(path, timeline)
        if series is None:
            return
        series.add_block(times, walls, values)
        if len(series.rows) >= self.batch_rows:
            series.send(self.rec, path)

    def flush(self, force: bool = False) -> None:
        """Send scalar rows older than ``batch_seconds`` (all of them with ``force``)."""
        now = time.monotonic()
        for path, series in self._series.items():
            if series.rows and (force or now - series.since >= self.batch_seconds):
                series.send(self.rec, path)

    def blueprint(self) -> rrb.Blueprint:
        return blueprint(self.streams, [p for p in self.primitives if p != "extra"] or [])

    def _stream_known(self, src: str, stream: str) -> bool:
        """Whether the stream is drawn: the first limits.MAX_RERUN_STREAMS are (a plot each), the
        rest only go into MCAP (counted in ``skipped``), so a flood of stream names cannot grow this."""
        if (src, stream) in self.streams:
            return True
        if len(self.streams) >= limits.MAX_RERUN_STREAMS:
            self.skipped += 1
            if not self._warned_streams:
                log.warning("Rerun: more than %d streams; %s/%s and later ones are recorded into MCAP only",
                            limits.MAX_RERUN_STREAMS, src, stream)
                self._warned_streams = True
            return False
        self.streams.append((src, stream))
        self.rec.send_blueprint(self.blueprint())  # a plot for the new stream
        return True

    def _time(self, log_ns: int, src: str | None, t: float | None) -> None:
        self.rec.reset_time()
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(log_ns, "ns"))
        if t is not None:
            self.rec.set_time(_own_timeline(src), duration=t)

    def _name_series(self, path: str, names: Sequence[str], colors: Sequence[tuple[int, int, int]] | None = None,
                     width: float | None = None) -> None:
        if path not in self._series_named:
            self.rec.log(path, rr.SeriesLines(names=list(names), colors=colors, widths=width), static=True)
            self._series_named.add(path)

    def log(self, item: Decoded, log_ns: int) -> None:
        if item.topic.startswith(RAW_PREFIX):
            self.log_raw(item, log_ns)
        else:
            handler = self._log.get(type(item.value))
            if handler is None or handler(item, log_ns) is False:
                return  # ServiceStats, joint commands and the like: MCAP only (commands lead to the states shown)
        self.logged += 1

    # ------------------------------------------------------------------ one per message type
    def log_raw(self, item: Decoded, log_ns: int) -> None:
        self._time(log_ns, None, None)
        self.rec.log("log/raw", rr.TextLog(f"{item.topic[len(RAW_PREFIX):]}: {item.error}: {item.detail}", level="WARN"))

    def log_recognition(self, item: Decoded, log_ns: int) -> bool | None:
        """One primitive's result for one frame, unless the stream's batches are drawn (see
        :meth:`log_recognition_batch`): per-primitive results only for streams with no batch seen."""
        r: RecognitionResult = item.value
        if (r.source, r.stream) in self._batched or not self._stream_known(r.source, r.stream):
            return False
        self._time(log_ns, r.source, r.stamp)
        base = f"recognition/{r.source}/{r.stream}"
        index = list(self.primitives).index(r.primitive) if r.primitive in self.primitives else len(self.primitives)
        self._name_series(f"{base}/{r.primitive}", [r.primitive], [primitive_color(r.primitive, index)], 2.0)
        self._scalars(f"{base}/{r.primitive}", _own_timeline(r.source), r.stamp, log_ns, np.array([r.probability]))
        if self.threshold is not None:
            self._threshold_point(base, r.source, r.stamp, log_ns)

    def log_recognition_batch(self, item: Decoded, log_ns: int) -> bool | None:
        """A RecognitionBatch as the same lanes as its per-primitive results would draw: per
        primitive, one row per frame at the frame's stamp, on ``recognition/{src}/{stream}/{primitive}``.

        From a stream's first batch on, its per-primitive results are not drawn (the classifier
        publishes both for the same frames while something subscribes to the per-primitive keys,
        and puts the batch first). The batch is one sample, so its frames share its log time; on
        ``wall_time`` they are spread back from it by their stamps' differences, at most to the
        stream's previous batch, so a run of frames is a run of points, not one vertical stroke."""
        b: RecognitionBatch = item.value
        stream = (b.source, b.stream)
        if not self._stream_known(*stream):
            return False
        self._batched.add(stream)
        stamps = np.asarray(b.stamp, dtype=float)
        probability = np.asarray(b.probability, dtype=float)  # (T, k)
        back_ns = np.rint((stamps[-1] - stamps) * 1e9)
        since = self._batch_wall.get(stream)
        limit = max(0, log_ns - since) if since is not None else 0
        walls = log_ns - np.clip(back_ns, 0, limit).astype(np.int64)
        self._batch_wall[stream] = log_ns
        self._time(log_ns, b.source, float(stamps[-1]))
        base = f"recognition/{b.source}/{b.stream}"
        timeline = _own_timeline(b.source)
        names = list(self.primitives)
        for j, primitive in enumerate(b.primitives):
            path = f"{base}/{primitive}"
            index = names.index(primitive) if primitive in self.primitives else len(names)
            self._name_series(path, [primitive], [primitive_color(primitive, index)], 2.0)
            self._scalar_rows(path, timeline, stamps, walls, probability[:, j:j + 1])
        if self.threshold is not None:  # a constant: the ends of the run draw the same line as every 0.5 s
            self._threshold_point(base, b.source, float(stamps[0]), int(walls[0]))
            self._threshold_point(base, b.source, float(stamps[-1]), log_ns)

    def _threshold_point(self, base: str, src: str, stamp: float, log_ns: int) -> None:
        """The threshold as a line under the stream's results: a point at most every 0.5 s of its clock."""
        last = self._threshold_at.get(base)
        if last is not None and 0 <= stamp - last < 0.5:
            return
        path = f"{base}/threshold"
        self._name_series(path, [f"threshold {self.threshold:g}"], [THRESHOLD_COLOR], 1.0)
        self._scalars(path, _own_timeline(src), stamp, log_ns, np.array([self.threshold]))
        self._threshold_at[base] = stamp

    def log_controller_event(self, item: Decoded, log_ns: int) -> None:
        e: ControllerEvent = item.value
        self._time(log_ns, "robot", e.sim_time)
        level = "WARN" if e.kind in ("rejected", "preempted", "posture_lost") else "INFO"
        text = f"{e.kind} {e.primitive} id={e.id}"
        if e.duration_s is not None:
            text += f" duration={e.duration_s:.3f}s"
        if e.target is not None:
            text += f" target={[round(x, 3) for x in e.target]}"
        if e.detail:
            text += f" ({e.detail})"
        self.rec.log(f"log/events/{item.topic.split('/')[1]}", rr.TextLog(text, level=level))

    def log_decision(self, item: Decoded, log_ns: int) -> None:
        d: DecisionEvent = item.value
        self._time(log_ns, d.source, d.stamp)
        verdict = "IS" if d.decision else "is no longer"
        self.rec.log(f"log/decisions/{d.source}/{d.stream}",
                     rr.TextLog(f"{d.source}/{d.stream} {verdict} {d.primitive} (P={d.probability:.3f})", level="INFO"))

    def log_error(self, item: Decoded, log_ns: int) -> None:
        e: ErrorReport = item.value
        self._time(log_ns, None, None)
        self.rec.log("log/errors", rr.TextLog(f"{e.service}: {e.key}: {e.code}: {e.detail} (x{e.count})", level="WARN"))

    def log_liveliness(self, item: Decoded, log_ns: int) -> None:
        v: LivelinessRecord = item.value
        self._time(log_ns, None, None)
        self.rec.log("log/services", rr.TextLog(f"{v.key} {'up' if v.alive else 'gone'}",
                                                level="INFO" if v.alive else "WARN"))

    def log_prediction(self, item: Decoded, log_ns: int) -> bool:
        """The effector's predicted path (forward kinematics of the predicted angles) as a 3D line
        and its predicted end as a point, beside the stream's robot, at most ``prediction_hz`` per
        primitive and stream (a final prediction always); the observed path is drawn from the
        stream's poses (see :meth:`_observed`)."""
        p: Prediction = item.value
        effector = self.effectors.get(p.primitive) or p.effector
        if self.geoms is None or effector is None or not p.positions or (p.source, p.stream) not in self.streams:
            return False
        base = f"{p.source}/{p.stream}"
        track = self._tracks.get((base, p.primitive))
        start = p.start_time if p.start_time is not None else p.stamp
        end = start + (p.duration_s or 0.0)
        if track is None or track.movement != p.movement:
            track = self._tracks[(base, p.primitive)] = _Track(p.movement, start, end, effector)
        track.start, track.end = start, end
        path = f"world/{base}/prediction/{p.primitive}"
        last = self._last_prediction.get(path)
        if not p.final and last is not None and 0 <= p.stamp - last < self.prediction_period:
            return False
        points = predicted_path(self.geoms.robot, self._last_q.get(base), p.dofs, p.positions, effector)
        if points is None:
            return False
        self._time(log_ns, p.source, p.stamp)
        log_predicted_path(self.rec, path, points)
        if p.end_position is not None:
            log_predicted_end(self.rec, f"{path}/end", p.end_position, p.final)
        self._last_prediction[path] = p.stamp
        return True

    def _observed(self, base: str, stamp: float, q: np.ndarray) -> None:
        """Extend the observed effector path of every movement of this stream being predicted
        (the pose was just computed for drawing, so the site position costs no extra kinematics)."""
        for (b, primitive), track in self._tracks.items():
            if b != base or not (track.start - 0.05 <= stamp <= track.end + 0.1):
                continue
            try:
                track.points.append(self.geoms.robot.site_position(track.effector, q))
            except KeyError:
                continue
            if len(track.points) >= 2:
                log_observed_path(self.rec, f"world/{base}/observed/{primitive}", track.points)

    def log_joint_state(self, item: Decoded, log_ns: int) -> bool | None:
        js: JointState = item.value
        src, stream = item.topic.split("/")[:2]
        if not self._stream_known(src, stream):
            return False
        self._time(log_ns, src, js.stamp)
        base = f"{src}/{stream}"
        if self.geoms is not None:
            self._pose(src, base, js)
        self._joint_plots(src, base, js, log_ns)

    def _pose(self, src: str, base: str, js: JointState) -> None:
        """The stream's figure at this frame, at most ``robot_hz`` per second of its clock."""
        last = self._last_pose.get(base)
        if not (last is None or js.stamp - last >= self.robot_period or js.stamp < last):
            return
        if base not in self._placed:
            self.rec.log(f"world/{base}", rr.Transform3D(translation=self.places.offset(base)), static=True)
            self._placed.add(base)
        self.geoms.log(self.rec, f"world/{base}", js.names, js.positions)
        self._last_pose[base] = js.stamp
        self._last_q[base] = self.geoms.joint_vector(js.names, js.positions)
        if self._tracks:
            self._observed(base, js.stamp, self._last_q[base])

    def _joint_plots(self, src: str, base: str, js: JointState, log_ns: int) -> None:
        plots = self._plot_index.get(js.names)
        if plots is None:
            index = {n: i for i, n in enumerate(js.names)}
            plots = self._plot_index[js.names] = [
                (prim, np.array([index[d] for d in dofs if d in index], dtype=np.intp))
                for prim, dofs in self.primitives.items()]
        for prim, idx in plots:
            if not len(idx):
                continue
            path = f"joints/{base}/{prim}"
            self._name_series(path, [js.names[i] for i in idx])
            self._scalars(path, _own_timeline(src), js.stamp, log_ns, js.positions[idx])


def _own_timeline(src: str | None) -> str:
    """The clock a source's messages carry: the file's for mocap, the simulator's otherwise."""
    return "source_time" if src == "mocap" else "sim_time"


def open_recording(*, rrd: str | None = None, connect: str | None = None, serve: bool = False,
                   bind: str = "127.0.0.1", port: int = 9876, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream with the requested sinks (.rrd file, live viewer, gRPC server on ``bind``)."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks: list = []
    if rrd:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if serve:
        sinks.append(rr.GrpcServerSink(bind_ip=bind, port=port))
    if not sinks:
        raise ValueError("no Rerun sink: give an .rrd path, a viewer URL or serve=True")
    rec.set_sinks(*sinks)
    return rec


class RerunThread(threading.Thread):
    """Logs to Rerun off the recorder's hot path; a full queue drops (and counts) instead of blocking."""

    def __init__(self, logger: RerunLogger, capacity: int) -> None:
        super().__init__(name="rerun", daemon=True)
        self.logger = logger
        self.queue: queue.Queue = queue.Queue(capacity)
        self.dropped = 0
        self._stopping = threading.Event()
        self.errors = 0
        #: Returns True while the MCAP writer is behind; Rerun then waits (its queue fills and
        #: drops) so the GIL goes to the file that must not lose anything.
        self.behind: Callable[[], bool] = lambda: False

    @classmethod
    def from_config(cls, cfg, rrd: str | None, service_log: logging.Logger) -> RerunThread:
        """From a RecorderConfig (rerun_*, robot_model, primitives, plot_dofs); ``rrd`` already expanded."""
        rec = open_recording(rrd=rrd, connect=cfg.rerun_connect,
                             serve=cfg.rerun_serve, bind=cfg.rerun_bind, port=cfg.rerun_port)
        model = resolve(cfg.robot_model)
        if not model.is_file():
            service_log.warning("robot model %s not found: no 3D robot in Rerun", cfg.robot_model)
        info = load_primitive_info(resolve(cfg.primitives))
        primitives = {name: dofs for name, (dofs, _) in info.items()}
        if not primitives:
            service_log.warning("no primitive files in %s: no per-primitive joint plots", cfg.primitives)
        kwargs = dict(robot_id=cfg.robot, primitives=primitives, effectors={n: e for n, (_, e) in info.items()},
                      extra_dofs=cfg.plot_dofs, robot_hz=cfg.rerun_robot_hz, threshold=cfg.rerun_threshold)
        try:
            logger = RerunLogger(rec, robot_model=model if model.is_file() else None, **kwargs)
        except Exception as exc:  # a model that does not compile: record anyway, without the 3D robot
            service_log.warning("cannot load robot model %s (%s): no 3D robot in Rerun", model, exc)
            logger = RerunLogger(rec, robot_model=None, **kwargs)
        rec.send_blueprint(logger.blueprint())
        if cfg.rerun_serve:
            service_log.info("Rerun gRPC server on %s:%d (rerun rerun+http://%s:%d/proxy)", cfg.rerun_bind,
                             cfg.rerun_port, cfg.rerun_bind, cfg.rerun_port)
        return cls(logger, cfg.rerun_queue)

    @property
    def logged(self) -> int:
        return self.logger.logged

    def put(self, item: Decoded, log_ns: int) -> None:
        try:
            self.queue.put_nowait((item, log_ns))
        except queue.Full:
            self.dropped += 1

    def run(self) -> None:
        while not (self._stopping.is_set() and self.queue.empty()):
            while self.behind() and not self._stopping.is_set():
                time.sleep(0.002)
            try:
                item, log_ns = self.queue.get(timeout=0.02)
            except queue.Empty:
                item = None
            try:
                if item is not None:
                    self.logger.log(item, log_ns)
                self.logger.flush()
            except Exception:  # a Rerun hiccup must not end the recording
                self.errors += 1
                if self.errors <= 3:
                    log.exception("Rerun logging failed for %s", item.topic if item else "a batch")
        self.logger.flush(force=True)

    def finish(self, timeout: float = 60.0) -> None:
        self._stopping.set()
        self.join(timeout)
        try:
            self.logger.rec.flush(timeout_sec=10.0)
        except Exception as exc:  # an unreachable viewer must not turn a clean stop into a failure
            log.warning("Rerun: could not flush every sink: %s", exc)
        try:
            self.logger.rec.disconnect()  # finishes the .rrd (footer) and closes viewer connections
        except Exception as exc:
            log.warning("Rerun: disconnect failed: %s", exc)


def rrd_throughput(path: str | Path, n: int = 20_000) -> dict:
    """Messages/s the Rerun logger sustains into an .rrd (joint frames 1:1 with recognition results)."""
    from shared import ares

    repo = Path(__file__).resolve().parents[2]
    rec = open_recording(rrd=str(path))
    logger = RerunLogger(rec, primitives=load_primitive_dofs(repo / "models" / "primitives"),
                         robot_model=repo / "models" / "robots" / "ares.xml")
    rec.send_blueprint(logger.blueprint())
    items = []
    for i in range(n // 2):
        pos = np.sin(0.01 * i + np.arange(132) * 0.1)
        items.append(Decoded("robot/ares/joint_states", "sensor_msgs/msg/JointState", b"", 0, i,
                             JointState(ares.DOF_NAMES, pos, stamp=0.01 * i, seq=i, stream="ares")))
        items.append(Decoded("recognition/robot/ares/jab", "RecognitionResult", b"", 0, i, RecognitionResult(
            source="robot", stream="ares", primitive="jab", seq=i, stamp=0.01 * i, probability=0.5,
            log_likelihood_ratio=0.0, decision=False, phase=0.5, n=2, frames=i)))
    t0 = time.perf_counter()
    now = time.time_ns()
    for k, item in enumerate(items):
        logger.log(item, now + k * 50_000)
    logger.flush(force=True)
    rec.flush()
    rec.disconnect()
    elapsed = time.perf_counter() - t0
    return {"rrd_msgs_per_s": round(len(items) / elapsed, 1), "rrd_messages": len(items),
            "rrd_robot_hz": 30.0, "rrd_bytes": Path(path).stat().st_size}
