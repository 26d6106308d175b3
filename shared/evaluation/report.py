"""Writing the evaluation: ``report.json`` (the contract of issue 16) and ``report.md`` (the
tables, the paper's Table I in a column beside ours).

Usage::

    write_reports(run_dir, [result.report, ...])   # report.json, report.md (+ one folder per model)
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shared.evaluation.evaluate import TABLE_I

DATASET_TITLES = {"ares": "Ares movements (robot, physics, with transitions)", "animations": "Animations (Bandai-Namco)",
                  "mocap": "Motion capture (CMU)", "human_strikes": "Human strikes (punch labelled)"}


def _clean(x: Any) -> Any:
    """JSON-safe: NaN/inf become null, numpy scalars plain numbers, tuples lists."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def to_json(report: dict) -> str:
    """One line of JSON (what ``ares eval --json`` prints last)."""
    return json.dumps(_clean(report), separators=(",", ":"))


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", label)


def _pct(x: float | None, digits: int = 2) -> str:
    return "–" if x is None else f"{100 * x:.{digits}f} %"


def _num(x: float | None, fmt: str = "{:.1f}") -> str:
    return "–" if x is None else fmt.format(x)


def model_markdown(report: dict) -> str:
    """The tables of one model's report."""
    ds = report["datasets"]
    ns = sorted({k for d in ds.values() for k in d["accuracy"]}, key=lambda k: int(k.split("=")[1]))
    lines = [f"## Model `{report['model']}`", ""]
    head = "| dataset | frames | " + " | ".join(f"ours {n}" for n in ns) + " | ours n=2 after onset | paper n=1 | paper n=2 | DTW |"
    lines += ["Per-frame accuracy (a frame is right when every classifier's decision matches its label):", "",
              head, "|" + "---|" * (head.count("|") - 1)]
    dtw = report.get("baseline_dtw", {}).get("datasets", {})
    for name, d in ds.items():
        paper = TABLE_I.get(name, {})
        row = [DATASET_TITLES.get(name, name), str(d["frames"])] + [_pct(d["accuracy"].get(n)) for n in ns]
        row += [_pct(d["accuracy_after_onset"].get("n=2")), _pct(paper.get("n=1")), _pct(paper.get("n=2")),
                _pct(dtw.get(name, {}).get("accuracy"))]
        lines.append("| " + " | ".join(row) + " |")
    if dtw:
        base = report["baseline_dtw"]
        lines += ["", f"DTW baseline: {base['split']}; threshold {base['threshold_rad']:.4f} rad RMS, "
                      f"{base['us_per_frame']:.1f} µs per frame (all five primitives); ours "
                      f"{_num(report.get('us_per_frame'), '{:.2f}')} µs per frame at n = 2. "
                      "Ours on the DTW's frames: " + ", ".join(f"{k} {_pct(v)}" for k, v in base["model_on_same_frames"].items())
                  + "."]
    for name, d in ds.items():
        lines += ["", f"### {DATASET_TITLES.get(name, name)} — per classifier (n = 2)", "",
                  "| classifier | recall | false-positive rate | precision | fires during punches |", "|---|---|---|---|---|"]
        for c, v in d["per_classifier"].items():
            lines.append(f"| {c} | {_pct(v.get('recall'))} | {_pct(v.get('fp_rate'), 3)} | {_pct(v.get('precision'))} | "
                         f"{_pct(v.get('fires_during_punch'))} |")
        lat = d["latency_ms"]
        if lat.get("movements"):
            lines += ["", f"Decision latency: median {_num(lat['median'])} ms, p90 {_num(lat['p90'])} ms over the "
                          f"{_pct(lat['detected'], 1)} of {lat['movements']} movements detected (the rest: never right and alone)."]
        if d.get("clips_with_false_positive") is not None:
            fps = d["false_positive_frames_by_clip"]
            worst = sorted(fps.items(), key=lambda kv: -kv[1])[:8]
            lines += ["", f"Units with a false positive: {_pct(d['clips_with_false_positive'], 1)} of {d['units']}"
                          + (" (each movement with its return and rest)" if name == "ares" else " clips")
                          + ("; most false-positive frames: " + ", ".join(f"{k} ({v})" for k, v in worst) if worst else "")]
        conf = d["confusion"]
        lines += ["", "Confusion (frames; columns: what the classifiers said):", "",
                  "| true \\ said | " + " | ".join(conf["columns"]) + " |", "|---|" + "---|" * len(conf["columns"])]
        for r, counts in zip(conf["rows"], conf["counts"]):
            lines.append(f"| {r} | " + " | ".join(str(x) for x in counts) + " |")
    if report.get("noise"):
        lines += ["", "### Robustness: Gaussian joint noise on the ares set (n = 2)", "",
                  "| noise | accuracy | after onset | recall (pooled) | false-positive rate (pooled) |", "|---|---|---|---|---|"]
        for sigma, v in report["noise"].items():
            lines.append(f"| {sigma}° | {_pct(v['accuracy'])} | {_pct(v['accuracy_after_onset'])} | {_pct(v['recall'])} | "
                         f"{_pct(v['fp_rate'], 3)} |")
    if report.get("punch"):
        p = report["punch"]
        held = ", ".join(f"{a} {'held out' if h else 'IN the fit'}" for a, h in p["held_out"].items())
        lines += ["", "### Punch (human strikes, either hand)", "",
                  f"Recall of punch-extension frames {_pct(p['recall'])}, false-positive rate on animations + mocap "
                  f"{_pct(p['fp_rate_animations_mocap'], 3)}; source `{report['settings'].get('punch', '?')}`; folds: {held}"
                  + ("" if p["leave_one_actor_out"] else " — so this is NOT a leave-one-actor-out figure") + "."]
    s = report.get("settings", {})
    lines += ["", f"Settings: {json.dumps(_clean(s))}"]
    return "\n".join(lines) + "\n"


def comparison_markdown(reports: Sequence[dict]) -> str:
    """Models side by side (an ablation table) at n = 2."""
    names = list(reports[0]["datasets"])
    head = "| model | " + " | ".join(names) + " | ares after onset | noise 1° | µs/frame |"
    lines = ["## Models side by side (n = 2)", "", head, "|" + "---|" * (head.count("|") - 1)]
    for r in reports:
        row = [f"`{r['model']}`"] + [_pct(r["datasets"][n]["accuracy"].get("n=2")) for n in names]
        row += [_pct(r["datasets"].get("ares", {}).get("accuracy_after_onset", {}).get("n=2")),
                _pct(r.get("noise", {}).get("1.0", {}).get("accuracy")), _num(r.get("us_per_frame"), "{:.2f}")]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def write_reports(run_dir: Path, reports: Sequence[dict], plots: dict[str, list[Path]] | None = None) -> Path:
    """report.json (the contract object for one model; ``{"models": [...]}`` for several, each also
    in ``<model>/report.json``) and report.md."""
    run_dir.mkdir(parents=True, exist_ok=True)
    for r in reports:
        sub = run_dir / slug(r["model"])
        sub.mkdir(exist_ok=True)
        (sub / "report.json").write_text(json.dumps(_clean(r), indent=1) + "\n")
    top = reports[0] if len(reports) == 1 else {"models": list(reports)}
    (run_dir / "report.json").write_text(json.dumps(_clean(top), indent=1) + "\n")
    md = ["# ares eval: Table I on this project's data", "",
          "Paper: Drumwright & Matarić, Table I (per data point). Ours: this run. Fractions as percent.", ""]
    if len(reports) > 1:
        md += [comparison_markdown(reports), ""]
    for r in reports:
        md.append(model_markdown(r))
        for p in (plots or {}).get(r["model"], []):
            md.append(f"![{p.stem}]({p.relative_to(run_dir).as_posix()})")
        md.append("")
    path = run_dir / "report.md"
    path.write_text("\n".join(md))
    return path
