"""How the harness scores a dataset: vocabularies, ignored frames, the punch, model specs."""

from __future__ import annotations

import numpy as np
import pytest

from shared import ares
from shared.evaluation.datasets import Clip, Dataset
from shared.evaluation.evaluate import (PUNCH, ROBOT_PRIMITIVES, Decisions, ModelSpec, ignore_mask, parse_model_spec,
                                        score_dataset)
from shared.evaluation.labels import Movement, label_frames

CLASSES = (*ROBOT_PRIMITIVES, PUNCH)


def strike_clip(name: str, actor: str, hand: str) -> Clip:
    times = np.arange(20) * 0.1
    movements = [Movement(PUNCH, 0.5, 0.9, f"{name}:5-9", hand=hand)]
    return Clip(name, np.zeros((20, ares.DOF_COUNT)), times, label_frames(times, movements), movements, actor=actor)


def test_human_strikes_scoring_counts_the_punch_and_ignores_robot_primitives_inside_punches():
    ds = Dataset("human_strikes", [strike_clip("a", "x", "right"), strike_clip("b", "y", "left")])
    dec = [np.zeros((20, 6), bool), np.zeros((20, 6), bool)]
    dec[0][5:10, 5] = True  # clip a: the punch found on every frame
    dec[0][6:8, 0] = True  # ... and jab fires during it: not scored there (reported for information)
    dec[1][8:10, 5] = True  # clip b: the punch found late (2 of 5 frames)
    dec[1][15, 1] = True  # a hook outside any punch: a false positive
    s = score_dataset(ds, Decisions(CLASSES, dec, dec), counts_punch=True)
    # frames: 40; wrong: clip b frames 5, 6, 7 (punch missed) and 15 (hook) -> 36 right
    assert s["accuracy"] == pytest.approx(36 / 40)
    punch = s["per_classifier"][PUNCH]
    assert punch["recall"] == pytest.approx(7 / 10) and punch["fp_rate"] == 0.0
    assert punch["recall_by_hand"] == {"left": pytest.approx(0.4), "right": 1.0}
    assert punch["recall_by_actor"] == {"x": 1.0, "y": pytest.approx(0.4)}
    jab = s["per_classifier"]["jab"]
    assert jab["recall"] is None and jab["fp"] == 0 and jab["fires_during_punch"] == pytest.approx(2 / 10)
    assert s["per_classifier"]["hook"]["fp"] == 1
    assert s["latency_ms"]["median"] == pytest.approx(150.0)  # 0 ms (jab ignored inside) and 300 ms
    assert s["clips_with_false_positive"] == 0.5 and s["false_positive_frames_by_clip"] == {"b": 1}


def test_punch_is_not_in_the_table_i_accuracy_where_there_are_no_punches():
    times = np.arange(10) * 0.1
    clip = Clip("walk", np.zeros((10, ares.DOF_COUNT)), times, np.full(10, "none"), [], actor="z")
    dec = np.zeros((10, 6), bool)
    dec[3, 5] = True  # a punch false positive
    s = score_dataset(Dataset("mocap", [clip]), Decisions(CLASSES, [dec], [dec]), counts_punch=False)
    assert s["accuracy"] == 1.0 and s["per_classifier"][PUNCH]["fp_rate"] == pytest.approx(0.1)
    counted = score_dataset(Dataset("mocap", [clip]), Decisions(CLASSES, [dec], [dec]), counts_punch=True)
    assert counted["accuracy"] == pytest.approx(0.9)


def test_ignore_mask_groups_vocabularies():
    labels = np.array(["none", "jab", "punch", "kick"])
    ign = ignore_mask(labels, CLASSES)
    assert ign[:, :5].tolist() == [[False] * 5, [False] * 5, [True] * 5, [True] * 5]
    assert ign[:, 5].tolist() == [False, True, False, True]


def test_model_specs():
    assert parse_model_spec("paper") == ModelSpec("paper")
    spec = parse_model_spec("paper:epsilon_deg=1.5,threshold=0.9", ["mix_samples=256"])
    assert spec.kwargs == {"epsilon_deg": 1.5, "threshold": 0.9, "mix_samples": 256}
    assert spec.label == "paper:epsilon_deg=1.5,mix_samples=256,threshold=0.9"
    with pytest.raises(ValueError, match="unknown recognizer model 'nope'; registered: paper"):
        parse_model_spec("nope")
    with pytest.raises(ValueError, match="key=value"):
        parse_model_spec("paper:oops")
    with pytest.raises(ValueError, match="n is set by the evaluation"):
        parse_model_spec("paper:n=3")
