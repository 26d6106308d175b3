"""What the fuzz and soak benchmarks share: a whole stack as real processes, and a probe session that
follows every service's stats, errors and the controller's events.

Usage::

    with running_stack(out_dir, primitives=("jab", "hook")) as (stack, probe):
        probe.stats["classifier/jab"].counters["frames_in"]
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

from shared import ares, keys  # noqa: E402
from shared.bus import free_tcp_endpoint  # noqa: E402
from shared.codec import CodecError, JointState, decode_message, encode_joint_state  # noqa: E402
from shared.messages import END_KINDS, ControllerEvent, ErrorReport, RecognitionResult, ServiceStats  # noqa: E402
from shared.stack import Stack  # noqa: E402


class Probe:
    """Stats (latest per service/instance), error-report counts, controller events and results."""

    def __init__(self, session, results_key: str = "recognition/*/*/*") -> None:
        self.session = session
        self.lock = threading.Lock()
        self.stats: dict[str, ServiceStats] = {}
        self.errors: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self.events: list[ControllerEvent] = []
        self.results: dict[tuple[str, str, str], list[RecognitionResult]] = defaultdict(list)
        self.result_gaps: dict[tuple[str, str, str], float] = defaultdict(float)  # longest wait between results, s
        self._last_result: dict[tuple[str, str, str], float] = {}
        self.keep_results = True
        self._subs = [session.declare_subscriber("service/*/*/stats", self._on_stats),
                      session.declare_subscriber(keys.ALL_ERRORS, self._on_error),
                      session.declare_subscriber(keys.events(ares.ROBOT), self._on_event),
                      session.declare_subscriber(results_key, self._on_result)]

    def _on_stats(self, sample) -> None:
        try:
            s = decode_message(ServiceStats, sample.payload.to_bytes())
        except CodecError:
            return
        with self.lock:
            self.stats[f"{s.service}/{s.instance}"] = s

    def _on_error(self, sample) -> None:
        try:
            e = decode_message(ErrorReport, sample.payload.to_bytes())
        except CodecError:
            return  # a fuzzed payload on an errors key
        with self.lock:
            self.errors[f"{e.service}/{e.instance}"][e.code] += e.count

    def _on_event(self, sample) -> None:
        try:
            e = decode_message(ControllerEvent, sample.payload.to_bytes())
        except CodecError:
            return
        with self.lock:
            self.events.append(e)

    def _on_result(self, sample) -> None:
        try:
            r = decode_message(RecognitionResult, sample.payload.to_bytes())
        except CodecError:
            return
        now = time.monotonic()
        key = (r.source, r.stream, r.primitive)
        with self.lock:
            last = self._last_result.get(key)
            if last is not None:
                self.result_gaps[key] = max(self.result_gaps[key], now - last)
            self._last_result[key] = now
            if self.keep_results:
                self.results[key].append(r)

    def counter(self, member: str, name: str) -> int:
        with self.lock:
            s = self.stats.get(member)
            return 0 if s is None else int(s.counters.get(name, 0))

    def end_of(self, request_id: str, timeout: float) -> ControllerEvent | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                end = next((e for e in self.events if e.id == request_id and e.kind in END_KINDS), None)
            if end is not None:
                return end
            time.sleep(0.02)
        return None


def member_key(member) -> str:
    """The stats key (service/instance) of a stack member."""
    service = {"simulator": "simulator", "controller": "controller", "classifier": "classifier",
               "recorder": "recorder", "replayer": "replayer"}[member.name]
    return f"{service}/{member.instance}"


@contextmanager
def running_stack(out: Path, primitives=ares.PRIMITIVES, record: bool = True,
                  recorder_args: tuple[str, ...] = (), ready_timeout: float = 180.0,
                  results_key: str = "recognition/*/*/*"):
    """Router (in this process), recorder, simulator (real time), controller and one classifier per
    primitive as processes, each with stats every 0.5 s; yields (stack, probe) once all are up."""
    out.mkdir(parents=True, exist_ok=True)
    stack = Stack(free_tcp_endpoint(), out / "logs")
    probe = Probe(stack.session, results_key)
    try:
        stats = ("--stats-period-s", "0.5")
        if record:
            stack.start("recorder", "--mcap", str(out / "run.mcap"), *stats, *recorder_args)
        stack.start("simulator", "--pace", "realtime", *stats)
        stack.start("controller", *stats)
        for p in primitives:
            stack.start("classifier", p, *stats, instance=p)
        stack.wait_ready(timeout=ready_timeout)
        yield stack, probe
    finally:
        stack.stop()


def rss_mb(stack) -> dict[str, float]:
    """Resident set of each member process, MB (0 when it is gone)."""
    out = {}
    for m in stack.members:
        try:
            out[member_key(m)] = psutil.Process(m.proc.pid).memory_info().rss / 2**20
        except psutil.NoSuchProcess:
            out[member_key(m)] = 0.0
    return out


def jab_frames(n: int = 60) -> np.ndarray:
    """(n, 132) Ares frames of the jab's first exemplar (other DOFs at zero): good input."""
    from shared.primitive import PRIMITIVES_DIR, Primitive

    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    full = np.zeros((n, ares.DOF_COUNT))
    full[:, [ares.DOF_NAMES.index(d) for d in jab.dofs]] = jab.exemplar_trajectory(0, np.linspace(0.0, 1.0, n))
    return full


def mocap_payload(q: np.ndarray, seq: int, stream: str, rate_hz: float = 100.0, inline: bool = False) -> bytes:
    return encode_joint_state(JointState(ares.DOF_NAMES, q, stamp=seq / rate_hz, seq=seq, stream=stream),
                              names_inline=inline)
