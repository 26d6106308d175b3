"""Run recognizers over the labelled datasets and measure them: the body of ``ares eval``.

Vocabularies and scoring (see ``docs/evaluation.md``):

* The **robot vocabulary** is the five primitives of Table I, run as one recognizer
  (``shared.recognition.recognizer.make_recognizer(model, primitives, n=n, **options)``) over
  every clip from a fresh stream state.
* On the human datasets the **punch** classifier runs beside it: the punch source's primitive
  for the clip's actor (leave-one-actor-out, :mod:`.punch`), its decision "either hand" (the
  stream or its mirror image).
* A classifier is not scored on frames of a class outside its vocabulary (the five robot
  primitives inside a human punch), and **accuracy** counts the robot five on every dataset plus
  the punch on datasets that have punch frames; on animations and mocap the punch's false
  positives are reported per classifier (and pooled in the ``punch`` block), not in the accuracy
  that is compared with Table I.

Usage::

    result = evaluate_model(ModelSpec("paper"), datasets, noise={0.5: noisy, ...}, dtw=baseline)
    result.report       # the JSON contract of issue 16 (plus extra keys)
    result.series       # arrays kept for the plots
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared import ares
from shared.evaluation import metrics
from shared.evaluation.datasets import Clip, Dataset
from shared.evaluation.dtw import DtwSpotter, tune_threshold
from shared.evaluation.labels import NONE, onset_mask
from shared.evaluation.progress import SILENT, Progress
from shared.evaluation.punch import PunchSource
from shared.mocap.segments import mirror_q
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition.recognizer import MODELS, make_recognizer, select_columns

ROBOT_PRIMITIVES = ares.PRIMITIVES
PUNCH = "punch"
#: Table I of the paper (per data point), and the contract's single figure per dataset.
TABLE_I = {"ares": {"n=1": 0.9661, "n=2": 0.9661}, "animations": {"n=1": 0.9994, "n=2": 0.9994},
           "mocap": {"n=1": 0.9997, "n=2": 0.9998}}
PAPER = {"ares": 0.9661, "animations": 0.9994, "mocap": 0.9997}
ONSET_S = 0.1
MAIN_N = 2
HUMAN_DATASETS = ("animations", "mocap", "human_strikes")
DTW_TRAIN_SHARE = 1 / 3


@dataclass(frozen=True)
class ModelSpec:
    """A registered model and the options it is built with (an ablation is a spec)."""

    model: str
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        if not self.options:
            return self.model
        return self.model + ":" + ",".join(f"{k}={json.dumps(v)}" for k, v in self.options)

    @property
    def kwargs(self) -> dict[str, Any]:
        return dict(self.options)


def parse_model_spec(text: str, extra: Sequence[str] = ()) -> ModelSpec:
    """``name`` or ``name:key=value,key=value`` (values as JSON where they parse, else strings),
    plus ``extra`` ``key=value`` options for every model; the model must be registered."""
    name, _, rest = text.partition(":")
    if name not in MODELS:
        raise ValueError(f"unknown recognizer model {name!r}; registered: {', '.join(sorted(MODELS))}")
    items = [x for x in rest.split(",") if x] + list(extra)
    options: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"model option {item!r} must look like key=value")
        if key == "n":
            raise ValueError("n is set by the evaluation (each of --n); do not pass it as a model option")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return ModelSpec(name, tuple(sorted(options.items())))


def robot_primitives(names: Sequence[str] = ROBOT_PRIMITIVES) -> list[Primitive]:
    return [Primitive.load(PRIMITIVES_DIR / f"{n}.json") for n in names]


# ------------------------------------------------------------------------------------------ running
def run_recognizer(rec, clip: Clip, mirrored: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Decisions and probabilities (T, k) of a recognizer over one clip from a fresh stream."""
    frames = mirror_q(clip.frames) if mirrored else clip.frames
    cols = select_columns(rec.dof_names, ares.DOF_NAMES)
    out = rec.batch(np.ascontiguousarray(frames[:, cols]), clip.times, rec.new_stream())
    return np.asarray(out.decision, dtype=bool), np.asarray(out.probability, dtype=np.float64)


@dataclass
class Decisions:
    """One dataset's results for one model at one n: per clip (T, K) arrays over ``classes``."""

    classes: tuple[str, ...]
    decisions: list[np.ndarray]
    probabilities: list[np.ndarray]


def has_punch_labels(ds: Dataset) -> bool:
    return any(np.any(c.labels == PUNCH) for c in ds.clips)


def run_dataset(ds: Dataset, robot_rec, punch_recs: Mapping[str | None, Any] | None) -> Decisions:
    """Robot vocabulary on every clip; the punch (either hand) beside it when ``punch_recs`` is given
    (actor → recognizer; the ``None`` entry for clips of actors without their own fold)."""
    classes = tuple(robot_rec.primitives) + ((PUNCH,) if punch_recs else ())
    decs, probs = [], []
    for clip in ds.clips:
        d, p = run_recognizer(robot_rec, clip)
        if punch_recs:
            rec = punch_recs.get(clip.actor, punch_recs.get(None))
            d_r, p_r = run_recognizer(rec, clip)
            d_l, p_l = run_recognizer(rec, clip, mirrored=True)
            d = np.hstack([d, (d_r | d_l)[:, :1]])
            p = np.hstack([p, np.maximum(p_r, p_l)[:, :1]])
        decs.append(d)
        probs.append(p)
    return Decisions(classes, decs, probs)


# ------------------------------------------------------------------------------------------ scoring
def ignore_mask(labels: np.ndarray, classes: Sequence[str]) -> np.ndarray:
    """(T, K): a classifier is not scored on frames of a class outside its vocabulary group."""
    robot = [c for c in classes if c != PUNCH]
    ign = np.zeros((labels.shape[0], len(classes)), dtype=bool)
    for k, c in enumerate(classes):
        group = {PUNCH} if c == PUNCH else set(robot)
        ign[:, k] = ~np.isin(labels, [*group, NONE])
    return ign


@dataclass
class Scored:
    summary: dict
    correct: np.ndarray  # (T,) per frame, for the plots


def score_dataset(ds: Dataset, res: Decisions, *, counts_punch: bool) -> dict:
    """The metrics of one dataset at one n (see the module docstring for what is counted)."""
    labels = ds.labels
    times = ds.times
    dec = np.concatenate(res.decisions) if res.decisions else np.zeros((0, len(res.classes)), bool)
    ign = ignore_mask(labels, res.classes)
    ign_acc = ign.copy()
    if PUNCH in res.classes and not counts_punch:
        ign_acc[:, res.classes.index(PUNCH)] = True
    onset = np.concatenate([onset_mask(c.times, c.movements, ONSET_S) for c in ds.clips]) if ds.clips else np.zeros(0, bool)
    per = metrics.classifier_rates(dec, labels, res.classes, ign)
    latencies: list = []
    fp_units, fp_by_clip, offset = [], {}, 0
    for clip, d in zip(ds.clips, res.decisions):
        sl = slice(offset, offset + len(clip))
        latencies += metrics.decision_latency(clip.times, d, res.classes, clip.movements, ign[sl])["latencies_s"]
        units = metrics.false_positive_units(d, clip.labels, res.classes, clip.part_starts(), ign_acc[sl])
        fp_units.append(units)
        if units.sum():
            fp_by_clip[clip.name] = int(units.sum())
        offset += len(clip)
    units = np.concatenate(fp_units) if fp_units else np.zeros(0)
    per_classifier = {}
    for c in res.classes:
        entry = {k: per[c][k] for k in ("recall", "fp_rate", "precision")}
        entry.update({k: per[c][k] for k in ("tp", "fp", "fn", "tn")})
        if c != PUNCH and np.any(labels == PUNCH):  # informational: how often it fires during punches
            inside = labels == PUNCH
            entry["fires_during_punch"] = float(dec[inside, res.classes.index(c)].mean())
        per_classifier[c] = entry
    if PUNCH in res.classes and np.any(labels == PUNCH):
        k = res.classes.index(PUNCH)
        hands = np.concatenate([_hands(c) for c in ds.clips])
        actors = np.concatenate([np.full(len(c), c.actor, dtype=object) for c in ds.clips])
        for what, key in (("recall_by_hand", hands), ("recall_by_actor", actors)):
            per_classifier[PUNCH][what] = {str(h): float(dec[(labels == PUNCH) & (key == h), k].mean())
                                           for h in sorted(set(key[labels == PUNCH].tolist()))}
    return {
        "accuracy": metrics.accuracy(dec, labels, res.classes, ign_acc),
        "accuracy_after_onset": metrics.accuracy(dec, labels, res.classes, ign_acc, mask=~onset),
        "per_classifier": per_classifier,
        "pooled": metrics.pooled_rates(dec, labels, res.classes, ign_acc),
        "pooled_after_onset": metrics.pooled_rates(dec, labels, res.classes, ign_acc, mask=~onset),
        "latency_ms": metrics.latency_summary(latencies),
        "confusion": metrics.confusion(dec, labels, res.classes, ign_acc),
        "clips_with_false_positive": float((units > 0).mean()) if units.size else None,
        "units": int(units.size),
        "false_positive_frames_by_clip": fp_by_clip,
    }


def _hands(clip: Clip) -> np.ndarray:
    out = np.full(len(clip), "", dtype=object)
    from shared.evaluation.labels import movement_index

    idx = movement_index(clip.times, clip.movements)
    for i, m in enumerate(clip.movements):
        out[idx == i] = m.hand
    return out


# ------------------------------------------------------------------------------------------ DTW
@dataclass
class DtwBaseline:
    threshold: float
    train_accuracy: float
    us_per_frame: float
    split_index: int  # ares frames [0, split) trained the threshold
    datasets: dict  # name -> {"accuracy", "frames", ...}
    decisions: dict  # name -> list of (T, K) per clip (ares: the held-out part only)
    classes: dict  # name -> classes


def _rate(clip: Clip) -> float:
    return float(1.0 / np.median(np.diff(clip.times))) if len(clip) > 1 else 100.0


def dtw_baseline(datasets: Mapping[str, Dataset], punch: Primitive | None, progress: Progress = SILENT,
                 train_share: float = DTW_TRAIN_SHARE) -> DtwBaseline:
    """Tune the spotter's threshold on the first ``train_share`` of the ares set's movement
    cycles, report it on the rest and on the other datasets, scored like the recognizers."""
    prims = robot_primitives()
    ares_ds = datasets["ares"]
    clip = ares_ds.clips[0]
    starts = clip.part_starts()
    split = int(starts[max(1, int(round(len(starts) * train_share)))]) if len(starts) > 1 else len(clip) // 3
    spotters: dict[float, DtwSpotter] = {}

    def spotter(rate: float) -> DtwSpotter:
        key = round(rate, 3)
        if key not in spotters:
            spotters[key] = DtwSpotter(prims, rate)
        return spotters[key]

    def punch_spotter(rate: float) -> DtwSpotter:
        key = (round(rate, 3), "punch")
        if key not in spotters:
            spotters[key] = DtwSpotter([punch], rate)
        return spotters[key]

    with progress.task("DTW baseline: scoring", total=sum(d.frame_count for d in datasets.values())) as advance:
        spotter(100.0).scores(clip.frames[:3])  # compile (numba, cached) before timing
        t0 = time.perf_counter()
        ares_scores = spotter(_rate(clip)).scores(clip.frames)
        us = (time.perf_counter() - t0) / len(clip) * 1e6
        advance(len(clip))
        threshold, train_acc = tune_threshold([ares_scores[:split]], [clip.labels[:split]], ROBOT_PRIMITIVES)
        out, decisions, classes = {}, {}, {}
        for name, ds in datasets.items():
            with_punch = punch is not None and name != "ares" and (name in HUMAN_DATASETS or has_punch_labels(ds))
            cls = ROBOT_PRIMITIVES + ((PUNCH,) if with_punch else ())
            per_clip = []
            for c in ds.clips:
                s = ares_scores if (name == "ares") else spotter(_rate(c)).scores(c.frames)
                d = DtwSpotter.decide(s, threshold)
                if with_punch:
                    ps = punch_spotter(_rate(c))
                    hit = (ps.scores(c.frames)[:, 0] < threshold) | (ps.scores(mirror_q(c.frames))[:, 0] < threshold)
                    d = np.hstack([d, hit[:, None]])
                per_clip.append(d)
                if name != "ares":
                    advance(len(c))
            if name == "ares":
                held = Dataset("ares", [Clip("ares", clip.frames[split:], clip.times[split:], clip.labels[split:],
                                             clip.movements, clip.actor, clip.source)])
                per_clip = [per_clip[0][split:]]
                score_on = held
            else:
                score_on = ds
            s = score_dataset(score_on, Decisions(cls, per_clip, per_clip), counts_punch=has_punch_labels(ds))
            out[name] = {"accuracy": s["accuracy"], "accuracy_after_onset": s["accuracy_after_onset"],
                         "frames": score_on.frame_count,
                         "per_classifier": {c: {k: v[k] for k in ("recall", "fp_rate")} for c, v in s["per_classifier"].items()}}
            decisions[name], classes[name] = per_clip, cls
    return DtwBaseline(threshold, train_acc, us, split, out, decisions, classes)


# ------------------------------------------------------------------------------------------ model
@dataclass
class ModelResult:
    report: dict
    series: dict = field(default_factory=dict)


def evaluate_model(spec: ModelSpec, datasets: Mapping[str, Dataset], *, ns: Sequence[int] = (1, 2, 4),
                   noise: Mapping[float, Dataset] | None = None, punch: PunchSource | None = None,
                   dtw: DtwBaseline | None = None, progress: Progress = SILENT, settings: dict | None = None) -> ModelResult:
    """Every dataset × n (× noise level at n = 2) for one model; the report dict of the contract."""
    prims = robot_primitives()
    ns = sorted(set(ns) | {MAIN_N})
    human = [n for n, ds in datasets.items() if n != "ares"]
    actors = sorted({c.actor for n in human for c in datasets[n].clips if np.any(c.labels == PUNCH)})
    results: dict[str, dict[int, Decisions]] = {name: {} for name in datasets}
    held_out: dict[str, bool] = {}
    us_per_frame = None
    total = len(ns) * sum(ds.frame_count for ds in datasets.values())
    with progress.task(f"{spec.label}: recognizing", total=total) as advance:
        for n in ns:
            rec = make_recognizer(spec.model, prims, n=n, **spec.kwargs)
            punch_recs = None
            if punch is not None and human:
                punch_recs = {}
                for actor in [None, *actors]:
                    prim, trained = punch(actor)
                    punch_recs[actor] = make_recognizer(spec.model, [prim], n=n, **spec.kwargs)
                    if actor is not None:
                        held_out[actor] = actor not in trained
            for name, ds in datasets.items():
                if name == "ares" and n == MAIN_N:
                    t0 = time.perf_counter()
                    results[name][n] = run_dataset(ds, rec, None)
                    us_per_frame = (time.perf_counter() - t0) / max(ds.frame_count, 1) * 1e6
                else:
                    results[name][n] = run_dataset(ds, rec, punch_recs if name != "ares" else None)
                advance(ds.frame_count)
    report: dict[str, Any] = {"model": spec.label, "datasets": {}}
    series: dict[str, Any] = {}
    for name, ds in datasets.items():
        by_n = {n: score_dataset(ds, results[name][n], counts_punch=has_punch_labels(ds)) for n in ns}
        main = by_n[MAIN_N]
        entry = {"frames": ds.frame_count, "clips": len(ds.clips),
                 "accuracy": {f"n={n}": by_n[n]["accuracy"] for n in ns},
                 "accuracy_after_onset": {f"n={n}": by_n[n]["accuracy_after_onset"] for n in ns},
                 "per_classifier": {c: {k: v[k] for k in ("recall", "fp_rate", "precision")}
                                    | {k: v[k] for k in v if k not in ("recall", "fp_rate", "precision")}
                                    for c, v in main["per_classifier"].items()},
                 "latency_ms": main["latency_ms"],
                 "confusion": main["confusion"],
                 "clips_with_false_positive": main["clips_with_false_positive"],
                 "units": main["units"],
                 "false_positive_frames_by_clip": main["false_positive_frames_by_clip"]}
        report["datasets"][name] = entry
        series[name] = {"by_n": by_n, "decisions": results[name][MAIN_N]}
    report["noise"] = {}
    if noise:
        rec = make_recognizer(spec.model, prims, n=MAIN_N, **spec.kwargs)
        with progress.task(f"{spec.label}: noise", total=sum(d.frame_count for d in noise.values())) as advance:
            for sigma, nds in sorted(noise.items()):
                s = score_dataset(nds, run_dataset(nds, rec, None), counts_punch=False)
                report["noise"][f"{sigma:.1f}"] = {"accuracy": s["accuracy"], "accuracy_after_onset": s["accuracy_after_onset"],
                                                   "recall": s["pooled"]["recall"], "fp_rate": s["pooled"]["fp_rate"],
                                                   "recall_after_onset": s["pooled_after_onset"]["recall"]}
                advance(nds.frame_count)
    if dtw is not None:
        base = {"accuracy": dtw.datasets["ares"]["accuracy"], "us_per_frame": dtw.us_per_frame,
                "threshold_rad": dtw.threshold, "train_accuracy": dtw.train_accuracy,
                "split": f"threshold tuned on ares frames [0, {dtw.split_index}) (the first {DTW_TRAIN_SHARE:.0%} of "
                         f"the movement cycles); ares figures on the rest",
                "datasets": dtw.datasets, "model_on_same_frames": {}}
        for name in dtw.datasets:
            res = results[name][MAIN_N]
            if name == "ares":
                clip = datasets["ares"].clips[0]
                held = Dataset("ares", [Clip("ares", clip.frames[dtw.split_index:], clip.times[dtw.split_index:],
                                             clip.labels[dtw.split_index:], clip.movements, clip.actor)])
                res = Decisions(res.classes, [res.decisions[0][dtw.split_index:]], [res.probabilities[0][dtw.split_index:]])
                ds = held
            else:
                ds = datasets[name]
            base["model_on_same_frames"][name] = score_dataset(ds, res, counts_punch=has_punch_labels(ds))["accuracy"]
        report["baseline_dtw"] = base
    report["us_per_frame"] = us_per_frame
    report["paper"] = dict(PAPER)
    report["paper_table_i"] = TABLE_I
    if punch is not None and human:
        acc = {}
        for name in ("animations", "mocap"):
            if name in datasets:
                acc[name] = results[name][MAIN_N]
        fp = sum(score_dataset(datasets[n], r, counts_punch=False)["per_classifier"][PUNCH]["fp"] for n, r in acc.items())
        neg = sum(score_dataset(datasets[n], r, counts_punch=False)["per_classifier"][PUNCH]["tn"] for n, r in acc.items())
        strikes = report["datasets"].get("human_strikes", {}).get("per_classifier", {}).get(PUNCH, {})
        report["punch"] = {"recall": strikes.get("recall"), "fp_rate_animations_mocap": (fp / (fp + neg)) if fp + neg else None,
                           "held_out": held_out, "leave_one_actor_out": bool(held_out) and all(held_out.values())}
    report["settings"] = {**(settings or {}), "n": list(ns), "options": dict(spec.options),
                          "load_average": list(os.getloadavg())}
    return ModelResult(report, series)
