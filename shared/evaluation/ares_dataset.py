"""The ``ares`` dataset (the paper's dataset 1): the simulated robot performing random primitives,
with rests at the guard and the transitions between them, recorded from the simulated joint
states over the real bus, every frame labelled from the controller's events.

How it is made (deterministic for a seed):

1. A private Zenoh router on a free loopback port; ``ares controller`` as a real process
   (``--max-queue`` large enough for the whole plan).
2. The plan, drawn with ``numpy.random.default_rng(seed)``: per movement a primitive (uniform),
   mixing parameters uniform in the box its exemplars span (the "exemplar range"), a duration
   uniform in [shortest, longest exemplar duration], and a rest at the guard uniform in
   ``rest_range_s``, rounded to whole ticks (the request's ``rest_s``: the controller holds the
   guard that long before starting). Every request is queued *before* sim time starts, so when each movement starts is
   decided by the controller on the sim clock, never by wall-clock timing.
3. ``ares sim --lockstep`` as a real process (physics on): each tick waits for the controller's
   command for it, so the run is deterministic and as fast as the two processes allow.
4. Frames from the first ``posture_achieved`` (the robot at the guard after start-up from the
   T-pose) to ``tail_s`` after the guard is regained after the last movement. A frame is
   labelled with the primitive from its ``started`` to its ``finished`` event (both inclusive,
   :mod:`shared.evaluation.labels`); rests, returns to the guard and transitions are ``none``.

A lockstep timeout, a lost frame or event, a rejected or preempted request: an error, not data.

Usage::

    clip = generate(AresSpec(seed=0, movements=400))    # see datasets.load_dataset("ares") for the cache
"""

from __future__ import annotations

import logging
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from shared import ares, keys
from shared.bus import free_tcp_endpoint
from shared.codec import CodecError, decode_joint_state, decode_message
from shared.control.client import perform
from shared.evaluation.labels import Movement, label_frames, movements_from_events
from shared.evaluation.progress import SILENT, Progress
from shared.messages import ControllerEvent, PerformRequest, ServiceStats
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.stack import Stack

log = logging.getLogger("ares.eval.ares")

DEFAULT_PRIMITIVES = ares.PRIMITIVES
ROBOT = "ares"
STALL_TIMEOUT_S = 60.0  # no new frame for this long (wall): the run is stuck
LOCKSTEP_TIMEOUT_S = 10.0  # a tick whose command takes this long is a failure, not a slow machine
SIMULATOR_START_S = 120.0  # the simulator waits this long for the controller, the queued plan as long for it
#: Everything whose change changes the data (for the cache key): the models and this code.
SOURCES = ["shared/control", "shared/physics.py", "shared/pacing.py", "shared/robot.py", "shared/primitive.py",
           "shared/interpolation.py", "shared/rbf.py", "shared/codec.py", "services/simulator", "services/controller",
           "shared/evaluation/ares_dataset.py", "shared/evaluation/labels.py"]
MODEL_FILES = ["models/robots/ares.xml", "models/primitives/guard.json"]


class GenerationError(RuntimeError):
    """The run did not produce a complete, deterministic dataset (the message says why)."""


@dataclass(frozen=True)
class AresSpec:
    """What the ``ares`` dataset is made of; every field enters the cache key."""

    seed: int = 0
    movements: int = 400
    primitives: tuple[str, ...] = DEFAULT_PRIMITIVES
    rest_range_s: tuple[float, float] = (0.1, 1.0)
    tail_s: float = 0.5
    rate_hz: float = 100.0

    def __post_init__(self) -> None:
        if self.movements < 1:
            raise ValueError("the ares dataset needs at least one movement")
        lo, hi = self.rest_range_s
        if not (0 <= lo <= hi <= 600):
            raise ValueError(f"rest_range_s must satisfy 0 ≤ lo ≤ hi ≤ 600, got {self.rest_range_s}")
        if not self.primitives:
            raise ValueError("give at least one primitive")

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class AresRun:
    """The recorded run: frames, labels and what was asked for."""

    frames: np.ndarray  # (T, 132) rad
    times: np.ndarray  # (T,) sim s
    labels: np.ndarray  # (T,) str
    movements: list[Movement]
    requests: list[PerformRequest]
    wall_s: float = 0.0
    sim_s: float = 0.0
    stats: dict = field(default_factory=dict)


def plan_requests(spec: AresSpec, primitives_dir: Path = PRIMITIVES_DIR) -> list[PerformRequest]:
    """The seeded plan: one PerformRequest per movement (ids ``m0000``, ``m0001``, …)."""
    rng = np.random.default_rng(spec.seed)
    prims = [Primitive.load(primitives_dir / f"{name}.json") for name in spec.primitives]
    boxes = [(p.exemplar_adverbs.min(axis=0), p.exemplar_adverbs.max(axis=0)) for p in prims]
    spans = [(float(p.durations.min()), float(p.durations.max())) for p in prims]
    out = []
    for i in range(spec.movements):
        k = int(rng.integers(len(prims)))
        lo, hi = boxes[k]
        params = rng.uniform(lo, hi)
        duration = float(rng.uniform(*spans[k]))
        rest = round(float(rng.uniform(*spec.rest_range_s)) * spec.rate_hz) / spec.rate_hz  # whole ticks
        out.append(PerformRequest(primitive=prims[k].name, params=[float(x) for x in params],
                                  duration_s=round(duration, 4), rest_s=rest, id=f"m{i:04d}"))
    return out


class _Recorder:
    """Collects joint states (by seq), controller events and the simulator's stats from the bus."""

    def __init__(self, session, robot: str) -> None:
        self.lock = threading.Lock()
        self.states: dict[int, tuple[float, np.ndarray]] = {}
        self.events: list[ControllerEvent] = []
        self.sim_stats: ServiceStats | None = None
        self.errors: list[str] = []
        self.last_frame_wall = time.monotonic()
        self.latest_stamp = -1.0
        self._subs = [session.declare_subscriber(keys.joint_states(robot), self._on_state),
                      session.declare_subscriber(keys.events(robot), self._on_event),
                      session.declare_subscriber(keys.service_stats("simulator", "eval-sim"), self._on_stats)]

    def _on_state(self, sample) -> None:
        try:
            s = decode_joint_state(sample.payload.to_bytes())
        except CodecError as exc:
            with self.lock:
                self.errors.append(f"undecodable joint state: {exc}")
            return
        if s.names != ares.DOF_NAMES:
            with self.lock:
                self.errors.append(f"joint state {s.seq} is not in the Ares layout")
            return
        with self.lock:
            self.states.setdefault(int(s.seq), (float(s.stamp), np.array(s.positions, dtype=np.float64)))
            self.latest_stamp = max(self.latest_stamp, float(s.stamp))
            self.last_frame_wall = time.monotonic()

    def _on_event(self, sample) -> None:
        try:
            ev = decode_message(ControllerEvent, sample.payload.to_bytes())
        except CodecError as exc:
            with self.lock:
                self.errors.append(f"undecodable controller event: {exc}")
            return
        with self.lock:
            self.events.append(ev)

    def _on_stats(self, sample) -> None:
        try:
            stats = decode_message(ServiceStats, sample.payload.to_bytes())
        except CodecError:
            return
        with self.lock:
            self.sim_stats = stats

    def undeclare(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def generate(spec: AresSpec, *, progress: Progress = SILENT, log_dir: Path | None = None) -> AresRun:
    """Run the robot over the bus and record the labelled dataset (see the module docstring)."""
    requests = plan_requests(spec)
    log_dir = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="ares-eval-"))
    stack = Stack(free_tcp_endpoint(), log_dir)
    recorder = _Recorder(stack.session, ROBOT)
    wall0 = time.monotonic()
    try:
        # The plan is queued before the simulator starts, and in lockstep a tick may take up to
        # LOCKSTEP_TIMEOUT_S: the controller's defaults (requests expire 3 s before a first tick,
        # a movement aborts after 0.5 s without one) are for a live robot, and on a loaded machine
        # the simulator's start alone took longer, so every request expired and the run waited
        # for a movement that would never come.
        stack.start("controller", "--robot", ROBOT, "--max-queue", str(len(requests) + 1), "--log-level", "WARNING",
                    "--stats-period-s", "0", "--max-wait-s", f"{SIMULATOR_START_S:g}",
                    "--tick-timeout-s", f"{LOCKSTEP_TIMEOUT_S:g}", instance="eval-controller")
        stack.wait_ready(timeout=180)
        with progress.task("ares: queueing the plan", total=len(requests)) as advance:
            for req in requests:
                reply = perform(stack.session, ROBOT, req, timeout_s=30.0)
                if reply is None or not reply.accepted:
                    raise GenerationError(f"controller did not accept {req.id} ({req.primitive}): "
                                          f"{'no reply' if reply is None else reply.reason}")
                advance()
        sim = stack.start("simulator", "--robot", ROBOT, "--lockstep", "--rate-hz", f"{spec.rate_hz:g}",
                          "--lockstep-timeout-s", f"{LOCKSTEP_TIMEOUT_S:g}", "--wait-subscriber-s", f"{SIMULATOR_START_S:g}",
                          "--stats-period-s", "1", "--log-level", "WARNING", instance="eval-sim")
        end_time = _run_until_done(stack, recorder, requests, spec, progress)
        sim.proc.terminate()
        try:
            sim.proc.wait(30)
        except Exception:
            sim.proc.kill()
            raise GenerationError(f"the simulator ignored SIGTERM; see {sim.log_path}") from None
        time.sleep(0.2)  # its last stats message (sent before it closed its session)
        wall = time.monotonic() - wall0
    finally:
        recorder.undeclare()
        codes = stack.stop()
    bad = {name: code for name, code in codes.items() if code != 0}
    if bad:
        raise GenerationError(f"processes exited with {bad}; logs in {log_dir}")
    return _assemble(recorder, requests, spec, end_time, wall)


def _run_until_done(stack: Stack, rec: _Recorder, requests: list[PerformRequest], spec: AresSpec,
                    progress: Progress) -> float:
    """Wait until the last movement has ended and the guard is regained, plus the tail; return that time."""
    last_id = requests[-1].id
    end_time: float | None = None
    with progress.task(f"ares: {len(requests)} movements (lockstep)", total=len(requests)) as advance:
        while True:
            for m in stack.members:
                if m.proc.poll() is not None:
                    raise GenerationError(f"{m.name} exited with {m.proc.returncode} during the run; see {m.log_path}")
            with rec.lock:
                finished = [e for e in rec.events if e.kind == "finished"]
                failed = [e for e in rec.events if e.kind in ("rejected", "preempted", "aborted", "expired")]
                if failed:
                    raise GenerationError(f"controller {failed[0].kind} {failed[0].id}: {failed[0].detail}")
                if end_time is None:
                    done = next((e for e in finished if e.id == last_id), None)
                    if done is not None:
                        back = next((e for e in rec.events if e.kind == "posture_achieved"
                                     and e.sim_time >= done.sim_time), None)
                        if back is not None:
                            end_time = back.sim_time + spec.tail_s
                latest, stalled = rec.latest_stamp, time.monotonic() - rec.last_frame_wall
                errors = list(rec.errors)
            if errors:
                raise GenerationError(errors[0])
            advance(completed=len(finished))
            if end_time is not None and latest >= end_time - 1e-9:
                return end_time
            if stalled > STALL_TIMEOUT_S:
                raise GenerationError(f"no joint state for {stalled:.0f} s (sim time {latest:.2f} s); "
                                      f"logs in {stack.log_dir}")
            time.sleep(0.05)


def _assemble(rec: _Recorder, requests: list[PerformRequest], spec: AresSpec, end_time: float,
              wall_s: float) -> AresRun:
    stats = rec.sim_stats
    if stats is None:
        raise GenerationError("no stats from the simulator: cannot tell whether lockstep held")
    timeouts = int(stats.counters.get("lockstep_timeouts", 0))
    if timeouts:
        raise GenerationError(f"{timeouts} lockstep timeouts (a command took > {LOCKSTEP_TIMEOUT_S:g} s): "
                              "the run is not deterministic; is the machine overloaded?")
    period = 1.0 / spec.rate_hz
    start_event = next((e for e in sorted(rec.events, key=lambda e: e.sim_time) if e.kind == "posture_achieved"), None)
    if start_event is None:
        raise GenerationError("the controller never reported the guard achieved")
    # The dataset runs from the guard achieved to the end: every frame in between must be here. The
    # frames before it are not data (the robot going to the guard); the very first may even be
    # published before this process's subscription has reached the simulator (a fresh clone's CI
    # lost seq 0 once, the controller having answered it at once).
    first = int(round(start_event.sim_time / period))
    last = int(round(end_time / period))
    missing = [k for k in range(first, last + 1) if k not in rec.states]
    if missing:
        raise GenerationError(f"joint states lost (e.g. seq {missing[:5]}); the dataset would have holes")
    times = np.array([rec.states[k][0] for k in range(first, last + 1)])
    frames = np.stack([rec.states[k][1] for k in range(first, last + 1)])
    movements = movements_from_events(rec.events)
    asked = {r.id: r for r in requests}
    got = {m.id: m for m in movements}
    if set(got) != set(asked) or any(got[i].label != asked[i].primitive for i in asked):
        raise GenerationError(f"performed movements do not match the plan ({len(got)} of {len(asked)})")
    labels = label_frames(times, movements)
    return AresRun(frames, times, labels, movements, requests, wall_s=wall_s, sim_s=float(times[-1] - times[0]),
                   stats={"sim_speed": stats.gauges.get("speed", 0.0), "lockstep_timeouts": timeouts,
                          "lockstep_wait_ms": stats.gauges.get("lockstep_wait_ms", 0.0)})
