"""Per-frame metrics of a vocabulary of classifiers against labelled frames (pure numpy).

Conventions (the paper's per-data-point accuracy, issue 16 item 3):

* ``decisions`` (T, k) bool: classifier ``classes[c]`` says yes on frame t.
* ``labels`` (T,) str: the class of each frame, ``"none"`` outside movements. Classifier c's
  *expected* decision is ``labels == classes[c]``; a label that is no classifier's (``none``, or a
  class outside the vocabulary) expects every classifier to say no.
* ``ignore`` (T, k) bool, optional: classifier c is not scored on frame t (e.g. the robot's five
  primitives inside a human punch, which may legitimately look like a jab).
* **accuracy**: the share of frames on which every scored classifier's decision equals its
  expected one (a frame with nothing scored is left out).
* per classifier: **recall** TP / (TP + FN) over its own frames (None when it has none),
  **fp_rate** FP / (FP + TN) over every other scored frame (None when there is none),
  **precision** TP / (TP + FP) (None when it never says yes).
* **confusion**: rows = true label, columns = what the vocabulary said: ``none`` (nobody), the one
  classifier that said yes, or ``several``; counts of frames.
* **decision latency** of a movement: from its start to the first frame inside it on which its
  own classifier says yes and every other scored classifier no (ms); a movement without such a
  frame is *missed* (counted, not timed).
* **clips with a false positive**: the share of units (clips, or parts of a clip such as a
  movement with its return and rest) in which some classifier says yes on a frame that is not its.

Usage::

    right = frame_correct(decisions, labels, classes)          # (T,) bool, NaN-free
    acc = accuracy(decisions, labels, classes, mask=~onset)     # frames in mask only
    rates = classifier_rates(decisions, labels, classes)        # {class: {"recall", "fp_rate", ...}}
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shared.evaluation.labels import NONE, Movement, movement_index

SEVERAL = "several"


def _check(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
           ignore: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(decisions, dtype=bool)
    lab = np.asarray(labels)
    if d.ndim != 2 or d.shape[1] != len(classes):
        raise ValueError(f"decisions must be (T, {len(classes)}) for classes {list(classes)}, got {d.shape}")
    if lab.shape != (d.shape[0],):
        raise ValueError(f"labels must be ({d.shape[0]},), got {lab.shape}")
    ign = np.zeros_like(d) if ignore is None else np.asarray(ignore, dtype=bool)
    if ign.shape != d.shape:
        raise ValueError(f"ignore must have the shape of decisions {d.shape}, got {ign.shape}")
    if len(set(classes)) != len(classes) or NONE in classes:
        raise ValueError(f"classes must be distinct names other than {NONE!r}: {list(classes)}")
    return d, lab, ign


def expected(labels: np.ndarray, classes: Sequence[str]) -> np.ndarray:
    """(T, k) bool: the decision each classifier should give on each frame."""
    lab = np.asarray(labels)
    return np.stack([lab == c for c in classes], axis=1) if len(classes) else np.zeros((lab.shape[0], 0), bool)


def frame_correct(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
                  ignore: np.ndarray | None = None) -> np.ndarray:
    """(T,) bool: every scored classifier agrees with the label on that frame."""
    d, lab, ign = _check(decisions, labels, classes, ignore)
    return np.all((d == expected(lab, classes)) | ign, axis=1)


def scored_frames(decisions: np.ndarray, ignore: np.ndarray | None) -> np.ndarray:
    """(T,) bool: frames on which at least one classifier is scored."""
    d = np.asarray(decisions, dtype=bool)
    return np.ones(d.shape[0], bool) if ignore is None else ~np.all(np.asarray(ignore, bool), axis=1)


def accuracy(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str], ignore: np.ndarray | None = None,
             mask: np.ndarray | None = None) -> float | None:
    """Share of (masked, scored) frames that are right; None when there is no such frame."""
    right = frame_correct(decisions, labels, classes, ignore)
    keep = scored_frames(decisions, ignore)
    if mask is not None:
        keep &= np.asarray(mask, dtype=bool)
    n = int(keep.sum())
    return float(right[keep].mean()) if n else None


def _ratio(num: int, den: int) -> float | None:
    return float(num) / den if den else None


def classifier_counts(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
                      ignore: np.ndarray | None = None, mask: np.ndarray | None = None) -> dict[str, dict[str, int]]:
    """TP, FP, FN, TN per classifier over the scored (and masked) frames."""
    d, lab, ign = _check(decisions, labels, classes, ignore)
    want = expected(lab, classes)
    keep = ~ign if mask is None else ~ign & np.asarray(mask, bool)[:, None]
    out = {}
    for c, name in enumerate(classes):
        k, yes, pos = keep[:, c], d[:, c], want[:, c]
        out[name] = {"tp": int((k & yes & pos).sum()), "fp": int((k & yes & ~pos).sum()),
                     "fn": int((k & ~yes & pos).sum()), "tn": int((k & ~yes & ~pos).sum())}
    return out


def rates(counts: dict[str, int]) -> dict[str, float | None]:
    """recall, fp_rate, precision from TP/FP/FN/TN (None where the denominator is 0)."""
    tp, fp, fn, tn = counts["tp"], counts["fp"], counts["fn"], counts["tn"]
    return {"recall": _ratio(tp, tp + fn), "fp_rate": _ratio(fp, fp + tn), "precision": _ratio(tp, tp + fp)}


def classifier_rates(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
                     ignore: np.ndarray | None = None, mask: np.ndarray | None = None) -> dict[str, dict]:
    """Per classifier: recall, fp_rate, precision and the counts behind them."""
    counts = classifier_counts(decisions, labels, classes, ignore, mask)
    return {name: {**rates(c), **c} for name, c in counts.items()}


def pooled_rates(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
                 ignore: np.ndarray | None = None, mask: np.ndarray | None = None) -> dict[str, float | None]:
    """recall and fp_rate pooled over the classifiers (ΣTP / Σpositives, ΣFP / Σnegatives)."""
    counts = classifier_counts(decisions, labels, classes, ignore, mask).values()
    total = {k: sum(c[k] for c in counts) for k in ("tp", "fp", "fn", "tn")}
    return rates(total)


def predicted_class(decisions: np.ndarray, classes: Sequence[str], ignore: np.ndarray | None = None) -> np.ndarray:
    """(T,) str: ``none`` when no scored classifier says yes, the one that does, or ``several``."""
    d = np.asarray(decisions, dtype=bool)
    if ignore is not None:
        d = d & ~np.asarray(ignore, dtype=bool)
    count = d.sum(axis=1)
    out = np.full(d.shape[0], NONE, dtype=object)
    one = count == 1
    if d.shape[1]:
        out[one] = np.asarray(classes, dtype=object)[np.argmax(d[one], axis=1)]
    out[count > 1] = SEVERAL
    return out


def confusion(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
              ignore: np.ndarray | None = None) -> dict:
    """Counts of frames: rows = true labels present, columns = none, each class, several."""
    d, lab, ign = _check(decisions, labels, classes, ignore)
    pred = predicted_class(d, classes, ign)
    columns = [NONE, *classes, SEVERAL]
    rows = [NONE, *classes] + sorted(set(lab.tolist()) - {NONE, *classes})
    rows = [r for r in rows if np.any(lab == r)]
    matrix = [[int(np.sum((lab == r) & (pred == c))) for c in columns] for r in rows]
    return {"rows": rows, "columns": columns, "counts": matrix}


def decision_latency(times: np.ndarray, decisions: np.ndarray, classes: Sequence[str],
                     movements: Sequence[Movement], ignore: np.ndarray | None = None) -> dict:
    """Per movement of a class in the vocabulary: seconds from its start to the first frame inside it
    where its classifier alone says yes. Returns {"latencies_s": [...] (None = missed), "labels"}."""
    times = np.asarray(times, dtype=np.float64)
    d = np.asarray(decisions, dtype=bool)
    ign = np.zeros_like(d) if ignore is None else np.asarray(ignore, bool)
    index = movement_index(times, movements)
    col = {c: i for i, c in enumerate(classes)}
    out, labels = [], []
    for i, m in enumerate(movements):
        if m.label not in col:
            continue
        c = col[m.label]
        frames = np.flatnonzero(index == i)
        if frames.size == 0:
            continue
        others = np.delete(d[frames] & ~ign[frames], c, axis=1).any(axis=1)
        alone = d[frames, c] & ~others
        hit = np.flatnonzero(alone)
        out.append(float(times[frames[hit[0]]] - m.start) if hit.size else None)
        labels.append(m.label)
    return {"latencies_s": out, "labels": labels}


def latency_summary(latencies_s: Sequence[float | None]) -> dict:
    """Median and p90 in ms over the detected movements, and the share detected."""
    found = np.array([x for x in latencies_s if x is not None], dtype=np.float64)
    n = len(latencies_s)
    if found.size == 0:
        return {"median": None, "p90": None, "detected": (0.0 if n else None), "movements": n}
    return {"median": float(np.median(found) * 1e3), "p90": float(np.percentile(found, 90) * 1e3),
            "detected": found.size / n, "movements": n}


def false_positive_units(decisions: np.ndarray, labels: np.ndarray, classes: Sequence[str],
                         starts: np.ndarray, ignore: np.ndarray | None = None) -> np.ndarray:
    """(units,) int: false-positive frames in each unit [starts[u], starts[u+1])."""
    d, lab, ign = _check(decisions, labels, classes, ignore)
    fp = np.any(d & ~expected(lab, classes) & ~ign, axis=1)
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size == 0:
        return np.zeros(0, dtype=np.int64)
    if starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= max(len(lab), 1):
        raise ValueError("unit starts must begin at 0 and increase inside the stream")
    return np.add.reduceat(fp.astype(np.int64), starts) if len(lab) else np.zeros(starts.size, np.int64)
