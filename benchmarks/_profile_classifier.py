"""Where the classifier service's CPU goes per frame: ``perf`` samples of the real service process
(``python -X perf``, so Python frames are named) under the phases of ``classifier_service.py``.

One service process (five primitives, ``--model``) per phase, launched under ``perf record -e
cpu-clock -g`` with sampling off until the phase starts (``--control`` fifo): ``throughput`` (50
streams, as fast as the publisher goes, BLOCK) and ``latency`` (one stream at 1 kHz). Each sample
is put in a stage by its stack (innermost Python frame that names a stage; samples of threads that
never run Python are the Zenoh runtime's); a stage's µs per frame = its samples / rate / frames the
service took in during the phase. Per-thread CPU from /proc (psutil) is printed beside, and with
``--no-perf`` the same phases run without perf and ``-X perf``, which gives perf's own overhead
(CPU µs per frame with and without).

Run: ``.venv/bin/python benchmarks/_profile_classifier.py [--model tracking] [--duration 8] [--latency-s 8]``
(needs ``perf`` on PATH; prints a table on stderr and a JSON line on stdout).
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("classifier_service_bench", REPO / "benchmarks" / "classifier_service.py")
cs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cs)

# innermost Python function (name, file ending) → stage; first match walking outwards wins
STAGES = (
    ("decode", ("decode_single", "decode_block", "_decode_one", "frame_offsets", "_uniform", "plan")),
    ("recognizer", ("push", "batch", "_merge", "_as_rows", "check_frames", "_push_checked", "step", "run")),
    ("encode", ("encode", "to_json", "_nullable", "_mixing", "result", "event", "result_estimates")),
    ("publish", ("_publish", "_per_primitive", "_events")),
    ("bookkeeping", ("_one_frame", "_block", "advance", "split_segments", "_count_jumps", "_process_stream",
                     "_stream")),
    ("group+payload", ("process",)),
    ("queue wake-up", ("_drain",)),
)
STAGE_OF = {name: stage for stage, names in STAGES for name in names}


def leaf_of(stack: list[tuple[str, str]]) -> str:
    """The innermost frame's kind; a kernel frame is named with the user frame that entered it."""
    if not stack:
        return "?"
    kind = leaf_kind(stack[0][1], stack[0][0])
    if kind != "kernel":
        return kind
    for sym, dso in stack:
        user = leaf_kind(dso, sym)
        if user != "kernel":
            return f"kernel<-{user}"
    return "kernel"


def leaf_kind(dso: str, sym: str) -> str:
    """What the innermost native frame is: Zenoh's Rust (the zenoh extension), numba JIT, numpy, CPython, kernel…"""
    d = dso.lower()
    if "zenoh" in d:
        return "zenoh"
    if "numpy" in d or "libopenblas" in d or "libscipy" in d:
        return "numpy"
    if "libpython" in d or d.endswith("/python") or "python3" in d:
        return "cpython"
    if "kernel" in d:
        return "kernel"
    if "libc" in d or "ld-linux" in d or "libm" in d:
        return "libc"
    if "perf-" in d and sym.startswith("py::"):
        return "cpython"
    return "other(jit)" if d in ("[unknown]", "") or "perf-" in d else Path(d).name


def parse_perf(data: Path) -> dict:
    """Samples per thread name, per stage, per (stage, leaf kind), per innermost Python function."""
    out = subprocess.run(["perf", "script", "-i", str(data), "-F", "comm,tid,ip,sym,dso"], capture_output=True,
                         text=True, check=False).stdout
    samples = []
    cur: list[tuple[str, str]] | None = None
    comm = ""
    for line in out.splitlines():
        if not line.strip():
            if cur is not None:
                samples.append((comm, cur))
            cur = None
            continue
        if not line[0].isspace():
            if cur is not None:
                samples.append((comm, cur))
            comm = line.split()[0]
            cur = []
            continue
        parts = line.strip().split(None, 1)
        rest = parts[1] if len(parts) > 1 else ""
        dso = rest[rest.rfind("(") + 1:-1] if rest.endswith(")") else ""
        sym = rest[:rest.rfind("(")].strip() if rest.endswith(")") else rest
        cur.append((sym, dso))
    if cur is not None:
        samples.append((comm, cur))
    threads: collections.Counter = collections.Counter()
    stages: collections.Counter = collections.Counter()
    detail: collections.Counter = collections.Counter()
    funcs: collections.Counter = collections.Counter()
    for comm, stack in samples:
        threads[comm] += 1
        py = [s for s, _ in stack if s.startswith("py::")]
        if not py:
            stages[f"no Python ({comm})"] += 1
            detail[(f"no Python ({comm})", leaf_of(stack))] += 1
            continue
        stage = "other Python"
        for s in py:
            name = s[4:].split(":", 1)[0]
            if name in STAGE_OF:
                stage = STAGE_OF[name]
                break
        leaf = leaf_of(stack)
        stages[stage] += 1
        detail[(stage, leaf)] += 1
        funcs[py[0][4:].split(":", 1)[0] + " / " + leaf] += 1
    return {"samples": len(samples), "threads": dict(threads.most_common()), "stages": dict(stages.most_common()),
            "detail": {f"{a} | {b}": n for (a, b), n in detail.most_common()},
            "functions": dict(funcs.most_common(40))}


def parse_py_spy(data: Path, freq: int, frames: int) -> dict:
    """The worker thread's samples (stacks through ``_drain``) by stage and by innermost line, in µs per frame.

    py-spy's raw lines: ``outer (file:line);…;inner (file:line) count``, idle threads left out."""
    stages: collections.Counter = collections.Counter()
    lines: collections.Counter = collections.Counter()
    total = worker = 0
    for line in data.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not count.isdigit():
            continue
        n = int(count)
        total += n
        frames_ = stack.split(";")
        if not any(f.startswith("_drain (") for f in frames_):
            continue
        worker += n
        stage = "other Python"
        for f in reversed(frames_):
            name = f.split(" (", 1)[0]
            if name in STAGE_OF:
                stage = STAGE_OF[name]
                break
        stages[stage] += n
        inner = frames_[-1]
        lines[inner.split(" (", 1)[0] + " " + inner.rsplit("/", 1)[-1].rstrip(")")] += n
    per = 1e6 / freq / max(1, frames)
    return {"samples": total, "worker_samples": worker,
            "worker_us_per_frame": round(worker * per, 2),
            "stages_us_per_frame": {k: round(v * per, 2) for k, v in stages.most_common()},
            "stages_share": {k: round(v / max(1, worker), 3) for k, v in stages.most_common()},
            "lines_us_per_frame": {k: round(v * per, 2) for k, v in lines.most_common(30)}}


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name of a process."""
    cpu: dict[str, float] = collections.defaultdict(float)
    for t in psutil.Process(pid).threads():
        try:
            name = Path(f"/proc/{pid}/task/{t.id}/comm").read_text().strip()
        except OSError:
            name = "?"
        cpu[name if name != "python" else f"python:{t.id}"] += t.user_time + t.system_time
    return dict(cpu)


class PerfService(cs.Service):
    """The benchmark's service process, launched under perf (sampling off until enable())."""

    def __init__(self, endpoint, stats, model, extra, tmp: Path, tag: str, freq: int, profiler: str,
                 py_spy: str) -> None:
        self.data = tmp / f"{tag}.data"
        self.ctl, self.ack = tmp / f"{tag}.ctl", tmp / f"{tag}.ack"
        self.profiler = profiler
        perf = profiler == "perf"
        self.perf = perf
        real_spawn = cs.spawn
        stats.latest.pop(f"classifier/bench-{model}", None)  # a previous phase's process: not this one's readiness
        if profiler == "py-spy":
            def spawn(args, **kw):
                env = {**os.environ, "PYTHONUNBUFFERED": "1"}
                return subprocess.Popen([py_spy, "record", "-r", str(freq), "-f", "raw", "-o",
                                         str(self.data), "--", sys.executable, *args], cwd=REPO, env=env, text=True,
                                        **kw)
            cs.spawn = spawn
        if perf:
            os.mkfifo(self.ctl)
            os.mkfifo(self.ack)

            def spawn(args, **kw):
                env = {**os.environ, "PYTHONUNBUFFERED": "1"}
                return subprocess.Popen(["perf", "record", "-q", "-e", "cpu-clock", "-F", str(freq), "-g", "-o",
                                         str(self.data), "--control", f"fifo:{self.ctl},{self.ack}", "-D", "-1", "--",
                                         sys.executable, "-X", "perf", *args], cwd=REPO, env=env, text=True, **kw)
            cs.spawn = spawn
        try:
            super().__init__(endpoint, stats, model, extra)
        finally:
            cs.spawn = real_spawn
        self.perf_proc = self.proc
        self.pid = psutil.Process(self.proc.pid).children()[0].pid if profiler != "none" else self.proc.pid
        self._ctl = open(self.ctl, "w") if perf else None  # noqa: SIM115 (kept open for the run)
        self._ack = open(self.ack) if perf else None  # noqa: SIM115

    def control(self, what: str) -> None:
        if self._ctl is not None:
            self._ctl.write(what + "\n")
            self._ctl.flush()
            self._ack.readline()

    def rss_mb(self) -> float:
        return psutil.Process(self.pid).memory_info().rss / 2**20

    def close(self) -> None:
        if self.profiler != "none":
            os.kill(self.pid, 15)  # the service stops on SIGTERM; perf then writes its file and exits
            self.perf_proc.wait(60)
            if self._ctl is not None:
                self._ctl.close()
                self._ack.close()
        else:
            super().close()


def phase(endpoint, session, stats, model, extra, tmp, tag, freq, profiler, py_spy, duration) -> dict:
    svc = PerfService(endpoint, stats, model, extra, tmp, tag, freq, profiler, py_spy)
    perf = profiler == "perf"
    try:
        time.sleep(1.0)
        before = stats.settled(svc.member)
        cpu0, wall0 = thread_cpu(svc.pid), time.monotonic()
        svc.control("enable")
        if tag.startswith("throughput"):
            figures = cs.service_throughput(endpoint, session, svc, duration)
        else:
            figures = cs.service_latency(endpoint, session, svc, duration)
        svc.control("disable")
        cpu1, wall1 = thread_cpu(svc.pid), time.monotonic()
        after = stats.settled(svc.member)
    finally:
        svc.close()
    frames = after.get("frames_in", 0) - before.get("frames_in", 0)
    cpu = {k: cpu1.get(k, 0.0) - cpu0.get(k, 0.0) for k in cpu1}
    out = {"figures": figures, "frames_in": frames, "wall_s": round(wall1 - wall0, 2),
           "cpu_us_per_frame": {k: round(1e6 * v / max(1, frames), 2) for k, v in sorted(cpu.items(), key=lambda x: -x[1])
                                if v > 0.005},
           "cpu_us_per_frame_total": round(1e6 * sum(cpu.values()) / max(1, frames), 2)}
    if perf:
        prof = parse_perf(svc.data)
        per = 1e6 / freq / max(1, frames)  # µs of CPU per sample per frame
        out["perf"] = {"samples": prof["samples"], "freq_hz": freq,
                       "threads_us_per_frame": {k: round(v * per, 2) for k, v in prof["threads"].items()},
                       "stages_us_per_frame": {k: round(v * per, 2) for k, v in prof["stages"].items()},
                       "stages_share": {k: round(v / prof["samples"], 3) for k, v in prof["stages"].items()},
                       "detail_us_per_frame": {k: round(v * per, 2) for k, v in prof["detail"].items()},
                       "functions_us_per_frame": {k: round(v * per, 2) for k, v in prof["functions"].items()}}
    if profiler == "py-spy":
        out["py_spy"] = parse_py_spy(svc.data, freq, frames)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default="tracking", choices=("tracking", "paper"))
    parser.add_argument("--duration", type=float, default=8.0, help="seconds of the throughput phase")
    parser.add_argument("--latency-s", type=float, default=8.0, help="seconds of the 1 kHz phase")
    parser.add_argument("--freq", type=int, default=2000, help="perf samples per second per thread")
    parser.add_argument("--profiler", default="py-spy", choices=("py-spy", "perf", "none"),
                        help="py-spy (Python lines of the worker thread), perf (threads and native libraries; "
                             "Python 3.11 has no -X perf, so no Python names), none (the overhead's baseline)")
    parser.add_argument("--py-spy", default="py-spy", help="the py-spy executable (pip install py-spy)")
    parser.add_argument("--phases", default="throughput,latency")
    parser.add_argument("--classifier-args", default="")
    args = parser.parse_args()
    load0 = os.getloadavg()
    endpoint = cs.free_tcp_endpoint()
    router = cs.open_router(endpoint)
    session = cs.open_session(cs.client_config(endpoint))
    stats = cs.StatsWatch(session)
    tmp = Path(tempfile.mkdtemp(prefix="ares-profile-classifier-"))
    cs.FRAMES_FILE.append(tmp / "frames.npy")
    np.save(cs.FRAMES_FILE[0], cs.frames_for())
    result: dict = {"model": args.model, "profiler": args.profiler}
    try:
        for tag in args.phases.split(","):
            duration = args.duration if tag == "throughput" else args.latency_s
            result[tag] = phase(endpoint, session, stats, args.model, args.classifier_args.split(), tmp, tag,
                                args.freq, args.profiler, args.py_spy, duration)
            print(json.dumps({tag: result[tag]}, indent=1), file=sys.stderr)
    finally:
        session.close()
        router.close()
    result["load_average"] = {"before": [round(x, 2) for x in load0], "after": [round(x, 2) for x in os.getloadavg()]}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
