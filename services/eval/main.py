"""``ares eval``: reproduce the paper's Table I on this project's data, with a DTW baseline,
noise, latency and plots (issue 16). Wiring only: the work is in ``shared/evaluation/``.

Builds (or reads from ``.cache/eval/``) the datasets — ``ares`` (the robot over the bus, simulator
in lockstep), ``animations``, ``mocap``, ``human_strikes``, and the user's ``--negatives`` /
``--positives`` — runs every requested recognizer model at each ``--n``, the noisy ares sets
and the DTW baseline, and writes ``recordings/eval/<UTC time>/``: ``report.json``, ``report.md``
(the paper's numbers beside ours) and PNG plots. ``--json`` prints each model's report as one
JSON line on stdout (the last line is the last model's); progress bars go to stderr.

Run: ``ares eval [--quick] [--model paper NAME:key=value,...] [--json]``
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from shared.config import ConfigError, load_config
from shared.evaluation import datasets as dsets
from shared.evaluation.ares_dataset import GenerationError
from shared.evaluation.cache import DEFAULT_CACHE_DIR, REPO
from shared.evaluation.evaluate import dtw_baseline, evaluate_model, parse_model_spec
from shared.evaluation.plots import report_plots
from shared.evaluation.progress import Progress
from shared.evaluation.punch import PUNCH_SOURCES, punch_source
from shared.evaluation.report import slug, to_json, write_reports
from shared.mocap import MocapFormatError
from shared.mocap.segments import SegmentFileError
from shared.mocap.skeletons import SkeletonMapError
from shared.recognition.recognizer import MODELS

log = logging.getLogger("ares.eval")


@dataclass
class EvalConfig:
    """Reproduce Table I on this project's data: datasets, every recognizer model, DTW baseline, report.

    examples:
      ares eval --quick
      ares eval --model paper --n 2 --json
    """

    model: list[str] = field(default_factory=list, metadata={
        "help": "recognizer models to evaluate, each NAME or NAME:key=value,... (several: --model A B:k=v; "
                "default every registered)"})
    model_option: list[str] = field(default_factory=list, metadata={"help": "key=value option given to every model"})
    quick: bool = field(default=False, metadata={"help": "few movements and few clips (under 2 minutes)"})
    json: bool = field(default=False, metadata={"help": "print each model's report as one JSON line on stdout"})
    datasets: list[str] = field(default_factory=lambda: list(dsets.BUILTIN), metadata={"help": "built-in datasets to use"})
    seed: int = field(default=0, metadata={"help": "seed of the ares plan (and of the noise)"})
    movements: int | None = field(default=None, metadata={"help": "movements in the ares set (default 400, --quick 6)"})
    n: list[int] = field(default_factory=lambda: [1, 2, 4], metadata={"help": "time points in the window to evaluate"})
    noise_deg: list[float] = field(default_factory=lambda: [0.5, 1.0, 2.0],
                                   metadata={"help": "Gaussian joint noise levels (degrees) added to the ares set"})
    negatives: list[str] = field(default_factory=list, metadata={"help": "GLOB of your own mocap: every frame 'none'"})
    positives: list[str] = field(default_factory=list, metadata={"help": "SEGMENTS.json of your own mocap (labelled inside)"})
    skeleton: str | None = field(default=None, metadata={"help": "skeleton map for --negatives (default: from joint names)"})
    mocap_root: str | None = field(default=None, metadata={"help": "mocap folder (default ../shared/mocap or $ARES_MOCAP_DIR)"})
    punch: str = field(default="committed", metadata={"help": f"punch source ({', '.join(sorted(PUNCH_SOURCES))}; 'none' to skip)"})
    dtw: bool = field(default=True, metadata={"help": "run the DTW baseline"})
    cache_dir: str | None = field(default=None, metadata={"help": "dataset cache (default .cache/eval)"})
    out_dir: str = field(default="recordings/eval", metadata={"help": "where the run folder is written"})
    progress: bool = field(default=True, metadata={"help": "progress bars on stderr"})
    log_level: str = field(default="WARNING", metadata={"help": "logging level"})

    def __post_init__(self) -> None:
        unknown = [d for d in self.datasets if d not in dsets.BUILTIN]
        if unknown:
            raise ConfigError(f"unknown datasets {unknown}; built in: {', '.join(dsets.BUILTIN)}")
        if not self.n or any(n < 1 for n in self.n):
            raise ConfigError("n must be ≥ 1")
        if any(not (math.isfinite(s) and s > 0) for s in self.noise_deg):
            raise ConfigError("noise_deg must be > 0")
        if self.movements is not None and self.movements < 1:
            raise ConfigError("movements must be ≥ 1")
        if self.punch != "none" and self.punch not in PUNCH_SOURCES:
            raise ConfigError(f"unknown punch source {self.punch!r}; known: {', '.join(sorted(PUNCH_SOURCES))}, none")
        try:
            self.specs = [parse_model_spec(m, self.model_option) for m in (self.model or sorted(MODELS))]
        except ValueError as exc:
            raise ConfigError(str(exc)) from None


def load_datasets(cfg: EvalConfig, progress: Progress) -> dict[str, dsets.Dataset]:
    cache = Path(cfg.cache_dir) if cfg.cache_dir else DEFAULT_CACHE_DIR
    out: dict[str, dsets.Dataset] = {}
    for name in cfg.datasets:
        options = {"seed": cfg.seed} if name == "ares" else {}
        if name == "ares" and cfg.movements is not None:
            options["movements"] = cfg.movements
        out[name] = dsets.load_dataset(name, quick=cfg.quick, mocap_root=cfg.mocap_root, cache_dir=cache,
                                       progress=progress, **options)
    if cfg.negatives:
        files = [p for g in cfg.negatives for p in dsets._expand(g)]
        out["negatives"] = dsets.negatives("negatives", files, skeleton=cfg.skeleton, cache_dir=cache, progress=progress)
    if cfg.positives:
        out["positives"] = dsets.positives("positives", cfg.positives, mocap_root=cfg.mocap_root, cache_dir=cache,
                                           progress=progress)
    empty = [n for n, d in out.items() if d.frame_count == 0]
    if empty:
        raise dsets.DatasetError(f"datasets without frames: {empty}")
    return out


def run(cfg: EvalConfig) -> int:
    progress = Progress(cfg.progress)
    t0 = time.monotonic()
    data = load_datasets(cfg, progress)
    noise = {}
    if "ares" in data:
        noise = {s: data["ares"].with_noise(s, seed=cfg.seed) for s in cfg.noise_deg}
    punch = None if cfg.punch == "none" else punch_source(cfg.punch)
    dtw = None
    if cfg.dtw and "ares" in data:
        dtw = dtw_baseline(data, punch(None)[0] if punch else None, progress)
    settings = {"quick": cfg.quick, "seed": cfg.seed, "punch": cfg.punch,
                "ares": {k: v for k, v in data["ares"].info.items() if k in ("spec", "sim_speed", "wall_s", "sim_s", "key")}
                if "ares" in data else None, "datasets_s": round(time.monotonic() - t0, 1)}
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    run_dir = Path(cfg.out_dir) if Path(cfg.out_dir).is_absolute() else REPO / cfg.out_dir
    run_dir = run_dir / stamp
    reports, plots = [], {}
    for spec in cfg.specs:
        result = evaluate_model(spec, data, ns=cfg.n, noise=noise, punch=punch, dtw=dtw, progress=progress,
                                settings=settings)
        reports.append(result.report)
        plots[result.report["model"]] = report_plots(result, data, run_dir / slug(spec.label))
    md = write_reports(run_dir, reports, plots)
    print(f"ares eval: wrote {md.parent} in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    if cfg.json:
        for r in reports:
            print(to_json(r), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(EvalConfig, argv, prog="ares eval")
    logging.basicConfig(level=cfg.log_level.upper(), format="%(asctime)s %(levelname)-7s %(name)s: %(message)s")
    try:
        return run(cfg)
    except (dsets.DatasetError, GenerationError, MocapFormatError, SegmentFileError, SkeletonMapError, ValueError) as exc:
        print(f"ares eval: error: {exc}", file=sys.stderr)
        return 2
