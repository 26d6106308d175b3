"""Benchmark of the §V classifier: µs per frame (batch) over n × j, per incremental call, table build.

Run: ``.venv/bin/python benchmarks/recognition.py``  (last line: one JSON object)
Targets: us_per_frame["n=2,j=12"] ≤ 1, incremental_us_per_call ≤ 3, table_build_s ≤ 5, and the
cost growing linearly in n·j (reported as the fitted µs per variable and the worst ratio of a
measured cell to that linear model). Streams are realistic: performances of the primitive at
random adverbs and durations with transitions, interleaved with other primitives' movements.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from shared.primitive import Primitive  # noqa: E402
from shared.recognition import Classifier, SamplingSettings  # noqa: E402
from shared.recognition.synthetic import realistic_stream, synthetic_primitive  # noqa: E402
from shared.recognition.tables import build_tables  # noqa: E402

NS = (1, 2, 4, 8)
JS = (3, 6, 12, 24)
FRAMES = 12_000
REPEATS = 7
TARGETS = {"n=2,j=12_us": 1.0, "incremental_us_per_call": 3.0, "table_build_s": 5.0}


def median_s(fn, repeats: int = REPEATS) -> float:
    fn()  # warm-up (compilation, caches)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return float(np.median(samples))


def main() -> dict:
    cache = Path(tempfile.mkdtemp(prefix="recognition-bench-"))
    grid: dict[str, float] = {}
    accuracy: dict[str, float] = {}
    for j in JS:
        prim = synthetic_primitive("strike", j, seed=j)
        others = [synthetic_primitive(f"other{s}", j, seed=1000 + 10 * j + s) for s in range(3)]
        frames, truth = realistic_stream(prim, FRAMES, seed=j, others=others)
        for n in NS:
            clf = Classifier(prim, n=n, cache_dir=cache)
            grid[f"n={n},j={j}"] = round(median_s(lambda: clf.batch(frames)) / len(frames) * 1e6, 4)
            if j == 12:
                accuracy[f"n={n}"] = round(float((clf.batch(frames).decision == truth).mean()), 4)

    # Linear model t = a + b·n·j fitted over the grid; report b and the worst relative deviation.
    nj = np.array([n * j for n in NS for j in JS], dtype=float)
    us = np.array([grid[f"n={n},j={j}"] for n in NS for j in JS])
    b, a = np.polyfit(nj, us, 1)
    deviation = float(np.max(np.abs(us - (a + b * nj)) / us))

    # Incremental: one push per frame from Python, n=2, j=12.
    prim = synthetic_primitive("strike", 12, seed=12)
    frames, _ = realistic_stream(prim, 20_000, seed=99, others=[synthetic_primitive("o", 12, seed=5)])
    clf = Classifier(prim, n=2, cache_dir=cache)
    rows = list(frames)

    def pushes() -> None:
        state = clf.new_stream()
        push = clf.push
        for row in rows:
            push(state, row)

    incremental = median_s(pushes, repeats=5) / len(rows) * 1e6

    # Tables of a 9-exemplar, 12-DOF primitive: the authored jab if present, else a synthetic one.
    jab_path = REPO / "models" / "primitives" / "jab.json"
    table_prim = Primitive.load(jab_path) if jab_path.exists() else synthetic_primitive("jab", 12, seed=1)
    settings = SamplingSettings()
    builds = [build_tables(table_prim, np.radians(0.75), settings) for _ in range(3)]
    build_s = float(np.median([t.build_s for t in builds]))
    table_mb = builds[0].nbytes / 1e6

    real = {}
    if jab_path.exists():
        others = [Primitive.load(REPO / "models" / "primitives" / f"{k}.json") for k in ("hook", "shield")]
        others = [o for o in others if o.dofs == table_prim.dofs]
        frames, _ = realistic_stream(table_prim, FRAMES, seed=7, others=others)
        jab = Classifier(table_prim, n=2, cache_dir=cache)
        real["jab_n=2_us_per_frame"] = round(median_s(lambda: jab.batch(frames)) / len(frames) * 1e6, 4)

    result = {
        "benchmark": "recognition",
        "frames_per_stream": FRAMES,
        "us_per_frame": grid,
        "linear_fit_us": {"intercept": round(float(a), 4), "per_variable": round(float(b), 5),
                          "max_relative_deviation": round(deviation, 3)},
        "incremental_us_per_call": round(incremental, 3),
        "table_build_s": round(build_s, 3),
        "table_mb": round(table_mb, 2),
        "table_primitive": table_prim.name + (" (models/primitives)" if jab_path.exists() else " (synthetic)"),
        "sampling": settings.as_dict(),
        "stream_accuracy_j12": accuracy,
        **real,
        "targets": TARGETS,
        "met": {
            "n=2,j=12_us": grid["n=2,j=12"] <= TARGETS["n=2,j=12_us"],
            "incremental_us_per_call": incremental <= TARGETS["incremental_us_per_call"],
            "table_build_s": build_s <= TARGETS["table_build_s"],
        },
    }
    return result


if __name__ == "__main__":
    print(json.dumps(main()))
