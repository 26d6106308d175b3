"""Primitives fitted from human mocap: the committed punch segments, the fit, ``ares fit``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shared import ares, rbf
from shared.mocap.retarget import Retargeter
from shared.mocap.segments import SegmentFile, SegmentFileError, cut_segment, fit_primitive, mirror_q
from shared.primitive import Primitive
from tests.conftest import mocap_path

REPO = Path(__file__).resolve().parents[2]
PUNCH = REPO / "models" / "primitives" / "segments" / "punch.json"


@pytest.fixture(scope="module")
def rt() -> Retargeter:
    return Retargeter()


@pytest.fixture(scope="module")
def mocap() -> Path:
    """The mocap folder, holding every file the punch segments are cut from (else one clear failure)."""
    for seg in SegmentFile.load(PUNCH).segments:
        mocap_path(seg.file)
    return mocap_path()


@pytest.fixture(scope="module")
def punch(rt, mocap) -> Primitive:
    return fit_primitive(SegmentFile.load(PUNCH), mocap, rt)


def test_punch_exemplars_reproduce_their_segments_and_end_at_their_adverbs(rt, punch, mocap):
    spec = SegmentFile.load(PUNCH)
    assert len(punch.exemplars) == len(spec.segments) == 5 and len(punch.dofs) == 12
    cols = [ares.DOF_NAMES.index(d) for d in punch.dofs]
    for i, seg in enumerate(spec.segments):
        q, times, duration, _ = cut_segment(seg, spec, mocap, rt)
        assert times[-1] == pytest.approx(duration)
        t = rbf.normalize_time(times)
        fitted = punch.exemplar_trajectory(i, t)
        assert np.mean((fitted - q[:, cols]) ** 2) < 1e-5
        assert punch.exemplars[i].duration_s == pytest.approx(duration, abs=1e-6)
        # between the fitted samples too: against the same segment retargeted at 3 kHz
        dense_q, dense_t, _, _ = cut_segment(seg, spec.model_copy(update={"resample_hz": 3000.0}), mocap, rt)
        between = punch.exemplar_trajectory(i, rbf.normalize_time(dense_t)) - dense_q[:, cols]
        assert np.degrees(np.abs(between).max()) < 2.0
        # the adverbs are where the fist ends up (Ares forward kinematics of the last frame)
        assert np.allclose(punch.exemplars[i].adverbs, rt.robot.site_position("r_fist", q[-1]), atol=1e-6)
    # a real punch: the fist ends well in front of the chest, the elbow nearly straight
    for ex in punch.exemplars:
        assert ex.adverbs[0] > 0.6
    elbow = punch.dofs.index("r_elbow_z")
    for i in range(len(punch.exemplars)):
        start, end = punch.exemplar_trajectory(i, np.array([0.0, 1.0]))[:, elbow]
        assert start > np.radians(100) and abs(end) < np.radians(40)  # right elbow flexion is +z


def test_punch_interpolates_between_exemplars(punch):
    mid = punch.adverb_ranges.mean(axis=1)
    coeffs, duration = punch.variation(mid)
    assert coeffs.shape == (12, 25) and 0.2 < duration < 0.3


@pytest.mark.regenerates
def test_the_committed_punch_is_what_ares_fit_makes(punch):
    """Same trajectories (1e-6 rad on a dense grid, at every exemplar and 9 interpolated points),
    durations, adverbs and metadata; not the same coefficients or hash: the fit's coefficients
    (up to ~1e7) carry rounding noise that another CPU's BLAS changes (measured: 3e-2 on a
    coefficient, 2e-9 rad on the trajectory)."""
    committed = Primitive.load(PUNCH.with_name("punch.primitive.json"))
    assert committed.differences(punch) == []


def test_mirror_swaps_sides_and_is_an_involution():
    q = np.random.default_rng(7).uniform(-1, 1, ares.DOF_COUNT)
    m = mirror_q(q)
    i = ares.DOF_NAMES.index
    assert m[i("r_elbow_z")] == -q[i("l_elbow_z")] and m[i("r_elbow_y")] == q[i("l_elbow_y")]
    assert m[i("spine_03_x")] == -q[i("spine_03_x")] and m[i("spine_03_y")] == q[i("spine_03_y")]
    assert np.array_equal(mirror_q(m), q)


def test_bad_segments_fail_clearly(tmp_path, rt, mocap):
    data = json.loads(PUNCH.read_text())
    data["segments"][1]["end"] = 9999
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(SegmentFileError, match=r"segments.1: frames 95..9999 outside dataset-1_punch_normal_002.bvh's 0..283"):
        fit_primitive(SegmentFile.load(bad), mocap, rt)
    data["segments"][1]["end"] = 90
    bad.write_text(json.dumps(data))
    with pytest.raises(SegmentFileError, match=r"segments.1: end \(90\) must be after start \(95\)"):
        SegmentFile.load(bad)


def test_ares_fit_writes_the_primitive(tmp_path, capsys, mocap):
    from services.fit.main import main

    out = tmp_path / "punch.json"
    assert main([str(PUNCH), "--mocap", str(mocap), "--output", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["exemplars"] == 5 and summary["rbf_mse_max_rad2"] < 1e-5
    assert Primitive.load(out).name == "punch"
    assert main([str(tmp_path / "missing.json")]) == 2
