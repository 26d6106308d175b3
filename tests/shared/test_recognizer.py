"""The recognizer interface: whole-body frames in, every primitive's decision out, models by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shared import ares
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition import Classifier, RecognitionInputError
from shared.recognition.recognizer import MODELS, make_recognizer, select_columns


@pytest.fixture(scope="module")
def prims() -> list[Primitive]:
    return [Primitive.load(PRIMITIVES_DIR / f"{n}.json") for n in ("jab", "uppercut")]


def test_paper_model_is_the_per_primitive_classifiers_side_by_side(prims, tmp_path: Path):
    rec = make_recognizer("paper", prims, n=2, cache_dir=tmp_path)
    assert rec.model == "paper" and rec.primitives == ("jab", "uppercut")
    assert set(rec.dof_names) == set(prims[0].dofs) | set(prims[1].dofs)
    t = np.linspace(0.0, 1.0, 40)
    body = np.zeros((t.size, ares.DOF_COUNT))
    body[:, select_columns(prims[0].dofs, ares.DOF_NAMES)] = prims[0].exemplar_trajectory(4, t)
    frames = body[:, select_columns(rec.dof_names, ares.DOF_NAMES)]
    out = rec.batch(frames, t * 0.4)
    assert out.decision.shape == (t.size, 2) and len(out) == t.size
    for i, p in enumerate(prims):
        alone = Classifier(p, n=2, cache_dir=tmp_path).batch(body[:, select_columns(p.dofs, ares.DOF_NAMES)])
        assert np.array_equal(out.probability[:, i], alone.probability)
        assert np.array_equal(out.decision[:, i], alone.decision)
    assert out.decision[5:, 0].all()  # the jab's own exemplar


def test_a_stream_state_carries_across_blocks(prims, tmp_path: Path):
    rec = make_recognizer("paper", prims[:1], n=4, cache_dir=tmp_path)
    t = np.linspace(0.0, 1.0, 30)
    frames = prims[0].exemplar_trajectory(0, t)
    whole = rec.batch(frames, t)
    state = rec.new_stream()
    parts = [rec.batch(frames[a:b], t[a:b], state) for a, b in ((0, 7), (7, 19), (19, 30))]
    assert np.array_equal(np.vstack([p.probability for p in parts]), whole.probability)


def test_bad_input_and_unknown_models_fail_clearly(prims, tmp_path: Path):
    rec = make_recognizer("paper", prims[:1], cache_dir=tmp_path)
    j = len(rec.dof_names)
    with pytest.raises(RecognitionInputError, match="shape"):
        rec.batch(np.zeros((3, j + 1)), np.zeros(3))
    with pytest.raises(RecognitionInputError, match="non-decreasing"):
        rec.batch(np.zeros((3, j)), np.array([0.0, 0.2, 0.1]))
    bad = np.zeros((3, j))
    bad[1, 2] = np.nan
    with pytest.raises(RecognitionInputError, match="frame 1 .* column 2"):
        rec.batch(bad, np.arange(3.0))
    with pytest.raises(ValueError, match="unknown recognizer model 'nope'; known: " + ", ".join(sorted(MODELS))):
        make_recognizer("nope", prims)
    with pytest.raises(ValueError, match="lack the DOFs"):
        select_columns(["no_such_dof"], ares.DOF_NAMES)
