"""Benchmark of the recognizers: the §V classifier (µs per frame over n × j, per incremental call,
table build) and the default ``tracking`` model (µs per primitive-frame, incremental, with and
without noise, and what each improvement costs).

Streams are realistic: performances of a synthetic j-DOF primitive at random adverbs and
durations with transitions, interleaved with other primitives' movements (``frames_per_stream``
frames). Every time is a median of repeats, as wall clock (the target's measure) and as process
CPU time (what the code costs; the machine's 2 cores are shared, so wall clock also holds other
processes' load — the load average is reported).

Keys of the JSON object (the last line printed):

* ``benchmark``: "recognition"; ``frames_per_stream``: frames of each timed stream.
* ``us_per_frame``: wall µs per frame of ``Classifier.batch`` over the stream, per ``"n=N,j=J"``
  (n time points, j DOFs); ``us_per_frame_cpu``: the same in process CPU µs.
* ``fast_settings``: the n = 2, j = 12 case with coarser tables (64 time bins, 2 cells per ε):
  wall and CPU µs per frame and its per-frame ``stream_accuracy``.
* ``linear_fit_us``: least-squares fit t = a + b·j + c·n·j of the CPU µs per frame, with the largest
  relative deviation; ``us_per_variable``: CPU µs per (frame × n × j) at a few (n, j).
* ``incremental_us_per_call`` / ``incremental_cpu_us_per_call``: µs per ``Classifier.push`` call
  from Python (n = 2, j = 12), one frame at a time.
* ``table_build_s``: median seconds to build the tables of the 9-exemplar, 12-DOF
  ``table_primitive`` (the committed jab) with the default ``sampling``; ``table_mb``: their size.
* ``stream_accuracy_j12``: per-frame accuracy (decision == ground truth) at j = 12 per n.
* ``jab_n=2_us_per_frame`` / ``jab_n=2_cpu_us_per_frame``: the committed jab's classifier on a
  stream of it and the primitives sharing its DOFs.
* ``load_average_1min``: before and after; ``cpu``: a note on the machine.
* ``targets``; ``met`` (wall clock) and ``met_cpu`` (CPU time): n=2,j=12 ≤ 1 µs per frame,
  incremental ≤ 3 µs per call, table build ≤ 5 s, and ``linear_in_n_j``: µs per variable never
  rises with n or j (within 10 %).
* ``tracking``: the default model over the five authored primitives on a whole-body kinematic
  stream (``shared.recognition.synthetic.body_stream``: random instances at random adverbs and
  durations, rests at the guard, returns; ``stream_frames`` frames at 100 Hz): per
  ``"noise=0"`` / ``"noise=1"`` (degrees of Gaussian joint noise) ``incremental_us_per_primitive_frame``
  (wall) and ``incremental_cpu_us_per_primitive_frame`` (one ``push`` per frame from Python, divided by
  the five primitives), ``batch_cpu_us_per_frame`` (all five) and ``hypotheses_per_frame`` (tracks
  followed, the cost driver); ``template_build_s`` (the jab's templates, no cache);
  ``without_cpu_us_per_primitive_frame``: the incremental CPU cost with each improvement switched
  off in turn (noise 0), to show what each costs; ``targets`` (≤ 5 µs per primitive-frame without
  noise, ≤ 20 at 1°) and ``met`` (on the wall figures).
* ``quick``: true for ``--quick`` (n ∈ {1, 2}, j ∈ {3, 12}, 1,000 frames, one repeat, one table
  build, a 600-frame tracking stream: a smoke test).

Run: ``.venv/bin/python benchmarks/recognition.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from shared import ares  # noqa: E402
from shared.primitive import Primitive  # noqa: E402
from shared.recognition import Classifier, SamplingSettings  # noqa: E402
from shared.recognition.synthetic import realistic_stream, synthetic_primitive  # noqa: E402
from shared.recognition.tables import build_tables  # noqa: E402
from shared.recognition.synthetic import Step, body_stream, random_adverbs  # noqa: E402

NS = (1, 2, 4, 8)
JS = (3, 6, 12, 24)
FRAMES = 12_000
REPEATS = 7
TARGETS = {"n=2,j=12_us": 1.0, "incremental_us_per_call": 3.0, "table_build_s": 5.0}


def timed(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU (process) seconds of fn over repeats, after a warm-up.
    The CPU figure is what the code costs; the wall figure also holds other processes' load."""
    fn()  # warm-up (compilation, caches)
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small grid, short streams, one repeat (smoke test)")
    args = parser.parse_args(argv)
    ns, js, frames_per_stream, repeats, builds_n = ((1, 2), (3, 12), 1_000, 1, 1) if args.quick else \
        (NS, JS, FRAMES, REPEATS, 3)
    cache = Path(tempfile.mkdtemp(prefix="recognition-bench-"))
    load_before = os.getloadavg()[0]  # the machine is shared: say how busy it was
    grid: dict[str, float] = {}
    grid_cpu: dict[str, float] = {}
    accuracy: dict[str, float] = {}
    for j in js:
        prim = synthetic_primitive("strike", j, seed=j)
        others = [synthetic_primitive(f"other{s}", j, seed=1000 + 10 * j + s) for s in range(3)]
        frames, truth = realistic_stream(prim, frames_per_stream, seed=j, others=others)
        for n in ns:
            clf = Classifier(prim, n=n, cache_dir=cache)
            wall_s, cpu_s = timed(lambda: clf.batch(frames), repeats)
            grid[f"n={n},j={j}"] = round(wall_s / len(frames) * 1e6, 4)
            grid_cpu[f"n={n},j={j}"] = round(cpu_s / len(frames) * 1e6, 4)
            if j == 12:
                accuracy[f"n={n}"] = round(float((clf.batch(frames).decision == truth).mean()), 4)
                if n == 2:
                    # Coarser discretization (the paper: speed "at the expense of accuracy by
                    # reducing sampling and interval search granularities").
                    fast = Classifier(prim, n=2, cache_dir=cache, time_bins=64, cells_per_epsilon=2)
                    fast_us, fast_cpu = (x / len(frames) * 1e6 for x in timed(lambda: fast.batch(frames), repeats))
                    fast_acc = float((fast.batch(frames).decision == truth).mean())

    # Growth: the per-frame features (time sets, unconstrained masses) cost ∝ j and are reused
    # by the n windows a frame belongs to; each extra window position adds ∝ j constrained
    # masses. So t = a + b·j + c·n·j; report that fit, and that the cost per variable does not
    # grow (no super-linear term).
    jj = np.array([j for n in ns for j in js], dtype=float)
    nj = np.array([n * j for n in ns for j in js], dtype=float)
    us = np.array([grid_cpu[f"n={n},j={j}"] for n in ns for j in js])  # CPU: load-independent
    design = np.column_stack([np.ones_like(nj), jj, nj])
    (a, bj, bnj), *_ = np.linalg.lstsq(design, us, rcond=None)
    deviation = float(np.max(np.abs(us - design @ np.array([a, bj, bnj])) / us))
    per_var = (us / nj).reshape(len(ns), len(js))  # rows: n, columns: j
    # Within 10 % noise, µs per variable never rises with n nor with j.
    sublinear = bool(np.all(per_var[1:] <= 1.1 * per_var[:-1]) and np.all(per_var[:, 1:] <= 1.1 * per_var[:, :-1]))

    # Incremental: one push per frame from Python, n=2, j=12.
    prim = synthetic_primitive("strike", 12, seed=12)
    frames, _ = realistic_stream(prim, 20 * frames_per_stream // 12, seed=99, others=[synthetic_primitive("o", 12, seed=5)])
    clf = Classifier(prim, n=2, cache_dir=cache)
    rows = list(frames)

    def pushes() -> None:
        state = clf.new_stream()
        push = clf.push
        for row in rows:
            push(state, row)

    incremental, incremental_cpu = (x / len(rows) * 1e6 for x in timed(pushes, repeats=min(repeats, 5)))

    # Tables of a 9-exemplar, 12-DOF primitive: the authored jab if present, else a synthetic one.
    jab_path = REPO / "models" / "primitives" / "jab.json"
    table_prim = Primitive.load(jab_path) if jab_path.exists() else synthetic_primitive("jab", 12, seed=1)
    settings = SamplingSettings()
    builds = [build_tables(table_prim, np.radians(0.75), settings) for _ in range(builds_n)]
    build_s = float(np.median([t.build_s for t in builds]))
    table_mb = builds[0].nbytes / 1e6

    real = {}
    if jab_path.exists():
        others = [Primitive.load(REPO / "models" / "primitives" / f"{k}.json") for k in ("hook", "shield")]
        others = [o for o in others if o.dofs == table_prim.dofs]
        frames, _ = realistic_stream(table_prim, frames_per_stream, seed=7, others=others)
        jab = Classifier(table_prim, n=2, cache_dir=cache)
        wall_s, cpu_s = timed(lambda: jab.batch(frames), repeats)
        real["jab_n=2_us_per_frame"] = round(wall_s / len(frames) * 1e6, 4)
        real["jab_n=2_cpu_us_per_frame"] = round(cpu_s / len(frames) * 1e6, 4)

    tracking = tracking_figures(600 if args.quick else 6000, min(repeats, 3), cache)

    result = {
        "benchmark": "recognition",
        "frames_per_stream": frames_per_stream,
        "us_per_frame": grid,
        "us_per_frame_cpu": grid_cpu,
        "fast_settings": {"time_bins": 64, "cells_per_epsilon": 2, "n=2,j=12_us": round(fast_us, 4),
                          "n=2,j=12_cpu_us": round(fast_cpu, 4),
                          "stream_accuracy": round(fast_acc, 4)},
        "linear_fit_us": {"model": "a + b*j + c*n*j", "a": round(float(a), 4), "b_per_dof": round(float(bj), 5),
                          "c_per_variable": round(float(bnj), 5), "max_relative_deviation": round(deviation, 3)},
        "us_per_variable": {f"n={n},j={j}": round(float(per_var[a_, b_]), 4)
                            for a_, n in enumerate(ns) for b_, j in enumerate(js) if (n, j) in ((1, 3), (2, 12), (8, 24))},
        "incremental_us_per_call": round(incremental, 3),
        "incremental_cpu_us_per_call": round(incremental_cpu, 3),
        "table_build_s": round(build_s, 3),
        "table_mb": round(table_mb, 2),
        "table_primitive": table_prim.name + (" (models/primitives)" if jab_path.exists() else " (synthetic)"),
        "sampling": settings.as_dict(),
        "stream_accuracy_j12": accuracy,
        **real,
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "cpu": "2 shared cores; wall-clock figures include other processes' load",
        "targets": TARGETS,
        "met_cpu": {
            "n=2,j=12_us": grid_cpu["n=2,j=12"] <= TARGETS["n=2,j=12_us"],
            "incremental_us_per_call": incremental_cpu <= TARGETS["incremental_us_per_call"],
        },
        "met": {
            "n=2,j=12_us": grid["n=2,j=12"] <= TARGETS["n=2,j=12_us"],
            "incremental_us_per_call": incremental <= TARGETS["incremental_us_per_call"],
            "table_build_s": build_s <= TARGETS["table_build_s"],
            "linear_in_n_j": sublinear,  # cost per variable never rises: at most linear in n·j
        },
        "tracking": tracking,
        "quick": args.quick,
    }
    return result


TRACKING_TARGETS = {"noise=0": 5.0, "noise=1": 20.0}


def tracking_figures(frames: int, repeats: int, cache: Path) -> dict:
    """The tracking model's costs on a whole-body stream of the five authored primitives."""
    from shared import ares
    from shared.recognition.recognizer import select_columns
    from shared.recognition.templates import TemplateSettings, build_templates
    from shared.recognition.tracking import TrackingRecognizer
    from shared.recognition.tracking_model import IMPROVEMENTS
    from shared.robot import Robot

    names = ares.PRIMITIVES
    prims = [Primitive.load(REPO / "models" / "primitives" / f"{n}.json") for n in names]
    rng = np.random.default_rng(17)
    steps = [Step("hold", 0.5)]
    while sum(st.seconds for st in steps) * 100.0 < frames:
        i = int(rng.integers(len(prims)))
        p = prims[i]
        steps += [Step("move", float(rng.uniform(p.durations.min(), p.durations.max())), i,
                       tuple(random_adverbs(p, rng))),
                  Step("goto", float(rng.uniform(0.5, 1.0))), Step("hold", float(rng.uniform(0.1, 1.0)))]
    q, t, _ = body_stream(prims, steps)
    q, t = q[:frames], t[:frames]

    def cost(rec, x) -> tuple[float, float]:
        rows = list(x)

        def pushes() -> None:
            state = rec.new_stream()
            push = rec.push
            for row, ti in zip(rows, t):
                push(state, row, ti)

        wall, cpu = timed(pushes, repeats)
        return wall / len(rows) * 1e6 / len(names), cpu / len(rows) * 1e6 / len(names)

    out: dict = {"stream_frames": int(len(t))}
    rec = TrackingRecognizer(prims, cache_dir=cache)
    cols = select_columns(rec.dof_names, ares.DOF_NAMES)
    met = {}
    for label, noise in (("noise=0", 0.0), ("noise=1", 1.0)):
        x = np.ascontiguousarray((q + np.radians(noise) * np.random.default_rng(3).standard_normal(q.shape))[:, cols])
        wall, cpu = cost(rec, x)
        batch_wall, batch_cpu = timed(lambda: rec.batch(x, t), repeats)
        out[label] = {"incremental_us_per_primitive_frame": round(wall, 3),
                      "incremental_cpu_us_per_primitive_frame": round(cpu, 3),
                      "batch_cpu_us_per_frame": round(batch_cpu / len(t) * 1e6, 3),
                      "hypotheses_per_frame": round(float(rec.batch(x, t).hypotheses.mean()), 2)}
        met[label] = wall <= TRACKING_TARGETS[label]
    x = np.ascontiguousarray(q[:, cols])
    without = {}
    for name in IMPROVEMENTS:
        other = TrackingRecognizer(prims, cache_dir=cache, **{name: False})
        xo = np.ascontiguousarray(q[:, select_columns(other.dof_names, ares.DOF_NAMES)])
        without[name] = round(cost(other, xo)[1], 3)
    limits = Robot.load().limits[select_columns(prims[0].dofs, ares.DOF_NAMES)]
    t0 = time.perf_counter()
    build_templates(prims[0], limits, TemplateSettings())
    out.update({"template_build_s": round(time.perf_counter() - t0, 3),
                "without_cpu_us_per_primitive_frame": without, "targets": TRACKING_TARGETS, "met": met})
    del x
    return out


if __name__ == "__main__":
    print(json.dumps(main()))
