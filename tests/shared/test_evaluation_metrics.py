"""Metrics on hand-made labels and decisions: each metric, and its edge cases."""

from __future__ import annotations

import numpy as np
import pytest

from shared.evaluation.labels import NONE, Movement, label_frames
from shared.evaluation.metrics import (SEVERAL, accuracy, classifier_rates, confusion, decision_latency,
                                       false_positive_units, frame_correct, latency_summary, pooled_rates,
                                       predicted_class)

CLASSES = ("jab", "hook")
#            0      1      2      3      4      5      6      7      8      9
LABELS = np.array(["none", "jab", "jab", "jab", "none", "hook", "hook", "none", "none", "none"])
DECIDE = np.array([
    [0, 0],  # 0 none:  right
    [0, 0],  # 1 jab:   missed
    [1, 0],  # 2 jab:   right
    [1, 1],  # 3 jab:   hook also says yes -> wrong
    [1, 0],  # 4 none:  jab false positive -> wrong
    [0, 1],  # 5 hook:  right
    [0, 1],  # 6 hook:  right
    [0, 0],  # 7 none:  right
    [0, 1],  # 8 none:  hook false positive -> wrong
    [0, 0],  # 9 none:  right
], dtype=bool)


def test_accuracy_is_every_classifier_right_on_a_frame():
    right = frame_correct(DECIDE, LABELS, CLASSES)
    assert right.tolist() == [True, False, True, False, False, True, True, True, False, True]
    assert accuracy(DECIDE, LABELS, CLASSES) == pytest.approx(0.6)
    assert accuracy(DECIDE, LABELS, CLASSES, mask=np.arange(10) >= 5) == pytest.approx(0.8)
    assert accuracy(DECIDE, LABELS, CLASSES, mask=np.zeros(10, bool)) is None  # nothing to count
    assert accuracy(np.zeros((0, 2), bool), np.array([], dtype=str), CLASSES) is None
    # a classifier that always says no is right on every none frame and wrong on every movement frame
    assert accuracy(np.zeros_like(DECIDE), LABELS, CLASSES) == pytest.approx(0.5)


def test_rates_per_classifier_and_pooled():
    r = classifier_rates(DECIDE, LABELS, CLASSES)
    assert (r["jab"]["tp"], r["jab"]["fn"], r["jab"]["fp"], r["jab"]["tn"]) == (2, 1, 1, 6)
    assert r["jab"]["recall"] == pytest.approx(2 / 3) and r["jab"]["fp_rate"] == pytest.approx(1 / 7)
    assert r["jab"]["precision"] == pytest.approx(2 / 3)
    assert (r["hook"]["tp"], r["hook"]["fn"], r["hook"]["fp"], r["hook"]["tn"]) == (2, 0, 2, 6)
    assert r["hook"]["recall"] == 1.0 and r["hook"]["fp_rate"] == pytest.approx(2 / 8) and r["hook"]["precision"] == 0.5
    pooled = pooled_rates(DECIDE, LABELS, CLASSES)
    assert pooled["recall"] == pytest.approx(4 / 5) and pooled["fp_rate"] == pytest.approx(3 / 15)
    # edge cases: no positives -> recall None; never says yes -> precision None; no negatives -> fp None
    none_only = classifier_rates(np.zeros((3, 1), bool), np.array([NONE] * 3), ("jab",))["jab"]
    assert none_only["recall"] is None and none_only["precision"] is None and none_only["fp_rate"] == 0.0
    all_jab = classifier_rates(np.ones((2, 1), bool), np.array(["jab", "jab"]), ("jab",))["jab"]
    assert all_jab["fp_rate"] is None and all_jab["recall"] == 1.0


def test_ignored_classifiers_are_not_scored():
    labels = np.array(["none", "punch", "punch", "none"])  # punch is not in the vocabulary here
    decide = np.array([[0, 0], [1, 0], [0, 0], [0, 0]], bool)
    # by default a class outside the vocabulary expects everyone to say no: the jab at frame 1 is wrong
    assert frame_correct(decide, labels, CLASSES).tolist() == [True, False, True, True]
    ignore = np.zeros_like(decide)
    ignore[1:3] = True  # inside the punch, neither is scored
    assert accuracy(decide, labels, CLASSES, ignore=ignore) == 1.0  # the punch frames drop out entirely
    r = classifier_rates(decide, labels, CLASSES, ignore=ignore)
    assert r["jab"]["fp"] == 0 and r["jab"]["tn"] == 2
    with pytest.raises(ValueError, match="shape"):
        accuracy(decide, labels, CLASSES, ignore=ignore[:2])


def test_confusion_has_none_each_class_and_several():
    pred = predicted_class(DECIDE, CLASSES)
    assert pred.tolist() == [NONE, NONE, "jab", SEVERAL, "jab", "hook", "hook", NONE, "hook", NONE]
    c = confusion(DECIDE, LABELS, CLASSES)
    assert c["rows"] == [NONE, "jab", "hook"] and c["columns"] == [NONE, "jab", "hook", SEVERAL]
    assert c["counts"] == [[3, 1, 1, 0], [1, 1, 0, 1], [0, 0, 2, 0]]
    assert sum(map(sum, c["counts"])) == len(LABELS)


def test_decision_latency_from_onset_to_the_first_right_and_alone_frame():
    times = np.arange(10) * 0.01
    movements = [Movement("jab", 0.01, 0.03, "j"), Movement("hook", 0.05, 0.06, "h"), Movement("kick", 0.08, 0.09, "k")]
    assert (label_frames(times, movements)[:7] == LABELS[:7]).all()
    lat = decision_latency(times, DECIDE, CLASSES, movements)
    assert lat["labels"] == ["jab", "hook"]  # kick: not a classifier here, not timed
    assert lat["latencies_s"] == pytest.approx([0.01, 0.0])  # frame 3 had hook too: 2 is the first alone
    never = decision_latency(times, np.zeros_like(DECIDE), CLASSES, movements)["latencies_s"]
    assert never == [None, None]
    s = latency_summary([0.01, 0.02, None, 0.05])
    assert s["median"] == pytest.approx(20.0) and s["p90"] == pytest.approx(44.0) and s["detected"] == 0.75
    assert latency_summary([None])["median"] is None and latency_summary([])["movements"] == 0


def test_clips_with_false_positives():
    units = false_positive_units(DECIDE, LABELS, CLASSES, np.array([0, 4, 7]))
    assert units.tolist() == [1, 1, 1]  # frame 3 (hook in a jab), 4 (jab in none), 8 (hook in none)
    assert false_positive_units(DECIDE, LABELS, CLASSES, np.array([0])).tolist() == [3]
    with pytest.raises(ValueError, match="unit starts"):
        false_positive_units(DECIDE, LABELS, CLASSES, np.array([1, 4]))


def test_shapes_and_names_are_checked():
    with pytest.raises(ValueError, match=r"decisions must be \(T, 2\)"):
        accuracy(DECIDE[:, :1], LABELS, CLASSES)
    with pytest.raises(ValueError, match="labels must be"):
        accuracy(DECIDE, LABELS[:3], CLASSES)
    with pytest.raises(ValueError, match="distinct names"):
        accuracy(DECIDE, LABELS, ("jab", "none"))
