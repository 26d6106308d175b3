"""The §V classifier: agreement with the pure-Python reference, the paper's rules, accuracy, errors."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from shared import rbf
from shared.primitive import Adverb, Exemplar, Primitive
from shared.recognition import Classifier, RecognitionInputError, SamplingSettings, sample_mixture_space
from shared.recognition.synthetic import performance, random_adverbs, synthetic_primitive
from shared.recognition.tables import LOG_FLOOR

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from reference_recognition import ReferenceClassifier  # noqa: E402

SMALL = dict(mix_samples=16, time_bins=64, samples_per_bin=2, cells_per_epsilon=2)


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    return tmp_path / "recognition-cache"


def _stream(prim: Primitive, other: Primitive, rng: np.random.Generator) -> np.ndarray:
    """Instance, other primitive, noise, constant: every branch of the chain rule gets exercised."""
    j = len(prim.dofs)
    parts = [
        performance(prim, random_adverbs(prim, rng), 12),
        performance(other, random_adverbs(other, rng), 6)[:, :j],
        rng.uniform(-2.0, 2.0, (4, j)),
        np.repeat(performance(prim, random_adverbs(prim, rng), 5)[2:3], 3, axis=0),
        performance(prim, prim.exemplar_adverbs[4], 8),
    ]
    return np.vstack(parts)


@pytest.mark.parametrize("seed,dofs,n", [(1, 1, 1), (2, 2, 2), (3, 3, 3), (4, 2, 5), (5, 3, 1), (6, 4, 2)])
def test_fast_classifier_agrees_with_the_reference(cache, seed, dofs, n):
    prim = synthetic_primitive("p", dofs, seed=seed)
    other = synthetic_primitive("q", dofs, seed=seed + 100)
    clf = Classifier(prim, n=n, cache_dir=cache, seed=seed, **SMALL)
    _, _, values = sample_mixture_space(prim, clf.settings)
    t = clf.tables
    ref = ReferenceClassifier(values, clf.settings, t.lo, t.inv_w, t.cells, clf.epsilon)
    frames = _stream(prim, other, np.random.default_rng(seed))
    got = clf.batch(frames)
    want = np.array(ref.classify(frames, n))
    np.testing.assert_allclose(got.log_likelihood_ratio, want[:, 0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.probability, want[:, 1], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.phase, want[:, 2])
    # Both outcomes occur, so the comparison covered matches and misses.
    assert got.decision.any() and not got.decision.all()


def test_push_and_batch_agree_exactly(cache):
    prim = synthetic_primitive("p", 5, seed=7)
    clf = Classifier(prim, n=3, cache_dir=cache, **SMALL)
    frames = _stream(prim, synthetic_primitive("q", 5, seed=8), np.random.default_rng(0))
    batch = clf.batch(frames)
    state = clf.new_stream()
    pushed = [clf.push(state, f) for f in frames]
    assert [r.log_likelihood_ratio for r in pushed] == batch.log_likelihood_ratio.tolist()
    assert [r.probability for r in pushed] == batch.probability.tolist()
    assert [r.decision for r in pushed] == batch.decision.tolist()
    assert [r.phase for r in pushed] == batch.phase.tolist()
    assert [r.frames for r in pushed] == list(range(1, len(frames) + 1))
    # A batch continuing a stream equals pushing the same frames.
    state2 = clf.new_stream()
    clf.batch(frames[:10], state=state2)
    np.testing.assert_array_equal(clf.batch(frames[10:], state=state2).log_likelihood_ratio,
                                  batch.log_likelihood_ratio[10:])
    clf.reset(state)
    assert state.frames == 0
    assert clf.push(state, frames[0]).log_likelihood_ratio == batch.log_likelihood_ratio[0]


# ------------------------------------------------------------------ the paper's examples (§V-A)
def _one_dof_primitive(curves, name="toy") -> Primitive:
    """A two-exemplar primitive (adverb 'reach' 0 and 1) with the given curves y(t) per DOF."""
    t = np.linspace(0.0, 1.0, 200)
    exemplars = []
    for reach, per_dof in enumerate(curves):
        coeffs = rbf.fit_coefficients(t, np.column_stack([c(t) for c in per_dof]), 25)
        exemplars.append(Exemplar(adverbs=[float(reach)], duration_s=1.0, coefficients=coeffs.tolist()))
    return Primitive(name=name, dofs=[f"d{i}" for i in range(len(curves[0]))],
                     adverbs=[Adverb(name="reach", min=0.0, max=1.0)], exemplars=exemplars)


def _bins_between(nbins, lo, hi):
    centers = (np.arange(nbins) + 0.5) / nbins
    return (centers >= lo) & (centers <= hi)


def test_time_set_of_a_value_is_where_the_mixture_space_reaches_it(cache):
    # Exemplars y = −1.5 t and y = −t: the mixture space reaches −0.9 only for t in [0.6, 0.9].
    prim = _one_dof_primitive([[lambda t: -1.5 * t], [lambda t: -1.0 * t]])
    clf = Classifier(prim, n=1, cache_dir=cache)
    got = clf.time_set(0, -0.9)
    slack = 1.0 / clf.time_bins + clf.epsilon / 1.0  # one bin + ε over the slowest slope
    assert got[_bins_between(clf.time_bins, 0.6 + slack, 0.9 - slack)].all()
    assert not got[~_bins_between(clf.time_bins, 0.6 - slack, 0.9 + slack)].any()


def test_earlier_frame_gives_the_q_to_1_hypothesis(cache):
    # The paper's Fig. 6 case: a value found in two intervals; the next value is drawn from
    # [q, 1] with q the start of the first interval.
    prim = _one_dof_primitive([[lambda t: 0.9 * np.sin(2 * np.pi * t)], [lambda t: 1.1 * np.sin(2 * np.pi * t)]])
    clf1 = Classifier(prim, n=1, cache_dir=cache)
    clf2 = Classifier(prim, n=2, cache_dir=cache)
    ts = clf2.time_set(0, 0.5)
    runs = np.flatnonzero(np.diff(np.concatenate([[0], ts.astype(int), [0]])))
    assert len(runs) == 4, "0.5 is reached on the way up and on the way down"
    q = int(np.flatnonzero(ts)[0])
    assert abs((q + 0.5) / clf2.time_bins - math.asin(0.5 / 1.1) / (2 * math.pi)) < 2.0 / clf2.time_bins
    x_now = 0.6
    suffix = np.arange(clf2.time_bins) >= q
    r1 = clf1.batch(np.array([[0.5]]))
    r2 = clf2.batch(np.array([[0.5], [x_now]]))
    expected = clf2.log_mass(0, 0.5, np.ones(clf2.time_bins, bool)) + clf2.log_mass(0, x_now, suffix) \
        - 2 * clf2.log_uniform
    assert r2.log_likelihood_ratio[1] == pytest.approx(expected, abs=1e-9)
    assert r2.log_likelihood_ratio[0] == r1.log_likelihood_ratio[0]
    # The suffix really restricts: the unrestricted mass of 0.6 differs.
    assert clf2.log_mass(0, x_now, suffix) != pytest.approx(clf2.log_mass(0, x_now, np.ones(clf2.time_bins, bool)))


def test_chain_rule_terms_for_two_dofs_and_two_frames(cache):
    prim = synthetic_primitive("p", 2, seed=11)
    clf = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    frames = performance(prim, random_adverbs(prim, np.random.default_rng(3)), 10)[4:6]
    a, b = frames
    every = np.ones(clf.time_bins, bool)
    t0a, t1a, t0b = clf.time_set(0, a[0]), clf.time_set(1, a[1]), clf.time_set(0, b[0])
    q = max(np.flatnonzero(t0a)[0], np.flatnonzero(t1a)[0])
    suffix = np.arange(clf.time_bins) >= q
    terms = [clf.log_mass(0, a[0], every), clf.log_mass(1, a[1], t0a),     # frame 1: d0, d1 | d0
             clf.log_mass(0, b[0], suffix), clf.log_mass(1, b[1], t0b & suffix)]  # frame 2
    got = clf.batch(frames).log_likelihood_ratio[1]
    assert got == pytest.approx(sum(terms) - 4 * clf.log_uniform, abs=1e-9)
    assert got > 0


def test_empty_intersection_gives_the_uniform(cache):
    prim = synthetic_primitive("p", 2, seed=12)
    clf = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    inside = performance(prim, prim.exemplar_adverbs[0], 5)[2]
    outside = inside.copy()
    outside[0] = 6.0  # DOF 0 never takes this value: its time set is empty
    assert not clf.time_set(0, 6.0).any()
    # n = 1: DOF 0 has zero mass (floored); DOF 1 conditions on ∅ → uniform, i.e. it adds 0.
    r = clf.batch(outside[None, :])
    assert r.log_likelihood_ratio[0] == pytest.approx(LOG_FLOOR - clf.log_uniform, abs=1e-9)
    assert r.probability[0] < 1e-300 and not r.decision[0]
    # n = 2: the earlier frame's empty set makes [q_min, 1] empty: the whole newer frame is uniform.
    r2 = clf.batch(np.vstack([outside, inside]))
    assert r2.log_likelihood_ratio[1] == pytest.approx(LOG_FLOOR - clf.log_uniform, abs=1e-9)
    # P(X|C̄) = (ε/2π)^(n·j): the uniform's log per variable.
    assert clf.log_uniform == pytest.approx(math.log(math.radians(0.75) / (2 * math.pi)))


# --------------------------------------------------------------------------------- accuracy
@pytest.fixture(scope="module")
def strike12(tmp_path_factory) -> tuple[Primitive, Path]:
    return synthetic_primitive("strike", 12, seed=21), tmp_path_factory.mktemp("rc")


@pytest.mark.parametrize("n", [1, 2, 4])
def test_exemplars_and_interpolations_are_recognized(strike12, n):
    prim, cache = strike12
    clf = Classifier(prim, n=n, cache_dir=cache)
    rng = np.random.default_rng(n)
    moves = [performance(prim, p, 80) for p in prim.exemplar_adverbs]
    moves += [performance(prim, random_adverbs(prim, rng), int(rng.integers(50, 150))) for _ in range(20)]
    rates = [clf.batch(m).decision.mean() for m in moves]
    assert np.mean(rates[:9]) >= 0.99, rates[:9]
    assert np.mean(rates[9:]) >= 0.99, rates[9:]


@pytest.mark.parametrize("n", [1, 2])
def test_other_movements_are_mostly_rejected(strike12, n):
    prim, cache = strike12
    clf = Classifier(prim, n=n, cache_dir=cache)
    rng = np.random.default_rng(100 + n)
    others = [synthetic_primitive(f"o{s}", 12, seed=s) for s in (31, 32, 33)]
    other = np.vstack([performance(o, random_adverbs(o, rng), 80) for o in others for _ in range(3)])
    noise = rng.uniform(-math.pi, math.pi, (300, 12))
    constant = np.repeat(rng.uniform(-1.5, 1.5, (10, 12)), 20, axis=0)
    # measured 0 of 720, 300 and 200 frames for n = 1 and 2
    assert clf.batch(other).decision.mean() <= 0.01
    assert clf.batch(noise).decision.mean() == 0.0
    assert clf.batch(constant).decision.mean() <= 0.01


def test_phase_tracks_normalized_time(strike12):
    prim, cache = strike12
    clf = Classifier(prim, n=2, cache_dir=cache)
    t = np.linspace(0, 1, 100)
    res = clf.batch(prim.trajectory(prim.exemplar_adverbs[2], t))
    # Away from the still start and end postures, the estimate is within a bin (1/128 = 0.0078):
    # median error measured 0.003, worst 0.063.
    mid = (t > 0.15) & (t < 0.85)
    assert np.median(np.abs(res.phase[mid] - t[mid])) < 0.005
    assert np.abs(res.phase[mid] - t[mid]).max() < 0.08
    assert ((res.phase >= 0) & (res.phase <= 1)).all()


# ----------------------------------------------------------------------------------- errors
def test_bad_frames_raise_a_clear_error_and_keep_the_state(cache):
    prim = synthetic_primitive("p", 3, seed=13)
    clf = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    state = clf.new_stream()
    good = performance(prim, prim.exemplar_adverbs[1], 5)
    clf.push(state, good[0])
    before = state.rf.copy(), state.rset.copy()
    with pytest.raises(RecognitionInputError, match=r"non-finite value \(nan\) in column 1 \(p_dof1\)"):
        clf.push(state, np.array([0.1, np.nan, 0.2]))
    with pytest.raises(RecognitionInputError, match="non-finite value \\(inf\\) in column 2"):
        clf.push(state, [0.1, 0.2, np.inf])
    with pytest.raises(RecognitionInputError, match="frame has 4 values, expected 3"):
        clf.push(state, np.zeros(4))
    with pytest.raises(RecognitionInputError, match=r"shape \(3,\)"):
        clf.push(state, np.zeros((2, 3)))
    np.testing.assert_array_equal(state.rf, before[0])
    np.testing.assert_array_equal(state.rset, before[1])
    assert clf.push(state, good[1]).frames == 2
    with pytest.raises(RecognitionInputError, match=r"shape \(T, 3\)"):
        clf.batch(np.zeros((5, 4)))
    bad = good.copy()
    bad[3, 0] = np.nan
    with pytest.raises(RecognitionInputError, match=r"frame 3 has a non-finite value \(nan\) in column 0 \(p_dof0\)"):
        clf.batch(bad)
    # push accepts lists and int arrays through the slow path, with the same result.
    s1, s2 = clf.new_stream(), clf.new_stream()
    assert clf.push(s1, good[0].tolist()) == clf.push(s2, good[0])


def test_parameters_are_validated(cache):
    prim = synthetic_primitive("p", 2, seed=14)
    with pytest.raises(ValueError, match="n must be"):
        Classifier(prim, n=0, cache_dir=cache)
    with pytest.raises(ValueError, match="epsilon_deg"):
        Classifier(prim, epsilon_deg=-1, cache_dir=cache)
    with pytest.raises(ValueError, match="threshold"):
        Classifier(prim, threshold=1.5, cache_dir=cache)
    with pytest.raises(TypeError, match="unknown sampling setting"):
        Classifier(prim, cache_dir=cache, mix_sample=3)
    with pytest.raises(ValueError, match="time_bins"):
        Classifier(prim, cache_dir=cache, time_bins=100)


def test_n_from_1_to_8_runs_and_history_only_removes_false_positives(strike12):
    prim, cache = strike12
    rng = np.random.default_rng(5)
    # A movement of the primitive played backwards: every frame is in the space, the order is not.
    backwards = performance(prim, random_adverbs(prim, rng), 100)[::-1]
    rates = {n: Classifier(prim, n=n, cache_dir=cache).batch(backwards).decision.mean() for n in range(1, 9)}
    # measured 1.0 for n = 1..3, then 0.99, 0.97, 0.95, 0.91, 0.76: each extra frame of history
    # can only reject more
    assert rates[1] == 1.0
    assert all(rates[n + 1] <= rates[n] for n in range(1, 8)), rates
    assert rates[8] <= 0.8, rates


def test_a_state_of_another_classifier_is_refused(cache):
    small = Classifier(synthetic_primitive("p", 2, seed=15), n=2, cache_dir=cache, **SMALL)
    big = Classifier(synthetic_primitive("q", 3, seed=16), n=2, cache_dir=cache, **SMALL)
    with pytest.raises(ValueError, match="different n or DOFs"):
        big.push(small.new_stream(), np.zeros(3))
    with pytest.raises(ValueError, match="different n or DOFs"):
        big.batch(np.zeros((4, 3)), state=small.new_stream())


def test_short_windows_use_the_frames_available(cache):
    prim = synthetic_primitive("p", 3, seed=17)
    frames = performance(prim, prim.exemplar_adverbs[3], 12)[3:6]
    r1 = Classifier(prim, n=1, cache_dir=cache, **SMALL).batch(frames[:1])
    r2 = Classifier(prim, n=2, cache_dir=cache, **SMALL).batch(frames[:2])
    r4 = Classifier(prim, n=4, cache_dir=cache, **SMALL).batch(frames)
    assert r4.log_likelihood_ratio[0] == r1.log_likelihood_ratio[0]
    assert r4.log_likelihood_ratio[1] == r2.log_likelihood_ratio[1]


# ------------------------------------------------------------------------ tables and sampling
def test_mixture_samples_are_the_primitive_trajectories(cache):
    prim = synthetic_primitive("p", 4, seed=18)
    settings = SamplingSettings(mix_samples=20, time_bins=64, samples_per_bin=2, seed=3)
    points, t, values = sample_mixture_space(prim, settings)
    assert points.shape == (20, 3) and t.shape == (128,) and values.shape == (20, 128, 4)
    np.testing.assert_array_equal(points[:9], prim.exemplar_adverbs)  # exemplars always included
    lo, hi = prim.exemplar_adverbs.min(axis=0), prim.exemplar_adverbs.max(axis=0)
    assert ((points >= lo) & (points <= hi)).all()
    for i in (0, 5, 13, 19):
        np.testing.assert_allclose(values[i], prim.trajectory(points[i], t), atol=1e-12)
    again, _, _ = sample_mixture_space(prim, settings)
    np.testing.assert_array_equal(again, points)  # seeded
    other, _, _ = sample_mixture_space(prim, SamplingSettings(mix_samples=20, time_bins=64, samples_per_bin=2, seed=4))
    assert not np.array_equal(other[9:], points[9:])


def test_tables_are_cached_by_content_hash(cache, caplog):
    prim = synthetic_primitive("p", 3, seed=19)
    first = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    assert not first.tables_loaded and first.table_info()["build_s"] > 0
    files = list(cache.glob("p-*.npz"))
    assert len(files) == 1
    second = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    assert second.tables_loaded
    frames = performance(prim, prim.exemplar_adverbs[2], 30)
    np.testing.assert_array_equal(first.batch(frames).log_likelihood_ratio, second.batch(frames).log_likelihood_ratio)
    # Another ε or another primitive file content gets its own tables.
    Classifier(prim, n=2, epsilon_deg=1.0, cache_dir=cache, **SMALL)
    Classifier(synthetic_primitive("p", 3, seed=20), n=2, cache_dir=cache, **SMALL)
    assert len(list(cache.glob("p-*.npz"))) == 3
    # A corrupt cache file is rebuilt, not trusted.
    files[0].write_bytes(b"not a table")
    with caplog.at_level("WARNING"):
        third = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    assert not third.tables_loaded and "unusable" in caplog.text
    np.testing.assert_array_equal(third.batch(frames).log_likelihood_ratio, first.batch(frames).log_likelihood_ratio)
    assert Classifier(prim, n=2, cache_dir=cache, **SMALL).tables_loaded


# ------------------------------------------------------------------ the authored primitives
PRIMITIVES = Path(__file__).resolve().parents[2] / "models" / "primitives"
STRIKES = ("jab", "hook", "elbow", "shield", "uppercut")


@pytest.fixture(scope="module")
def strikes(tmp_path_factory) -> dict[str, Classifier]:
    cache = tmp_path_factory.mktemp("rc-strikes")
    return {name: Classifier(Primitive.load(PRIMITIVES / f"{name}.json"), n=2, cache_dir=cache) for name in STRIKES}


def test_authored_primitives_recognize_their_own_movements(strikes):
    rng = np.random.default_rng(41)
    for name, clf in strikes.items():
        prim = clf.primitive
        moves = [performance(prim, p, 100) for p in prim.exemplar_adverbs]
        moves += [performance(prim, random_adverbs(prim, rng), int(rng.integers(60, 140))) for _ in range(10)]
        rate = float(np.mean(np.concatenate([clf.batch(m).decision for m in moves])))
        assert rate >= 0.99, (name, rate)


def test_authored_primitives_mostly_reject_each_other(strikes):
    # Strikes over the same arm's DOFs all leave from and return to the guard posture, so the
    # frames near the start and end are shared: measured 9.0-15.0 % accepted (worst: shield's
    # classifier on jabs), the rest rejected.
    rng = np.random.default_rng(42)
    rates = {}
    for name, clf in strikes.items():
        for other_name, other in strikes.items():
            if other_name == name or other.dofs != clf.dofs:
                continue
            frames = np.vstack([performance(other.primitive, random_adverbs(other.primitive, rng), 100) for _ in range(5)])
            rates[(name, other_name)] = float(clf.batch(frames).decision.mean())
    assert len(rates) == 8  # left arm: jab, hook, shield (3 x 2); right arm: elbow, uppercut (2 x 1)
    assert max(rates.values()) <= 0.17, rates


def test_many_dofs_do_not_underflow(cache):
    # 200 DOFs of which most take values far outside the space: hundreds of uniform and floored
    # terms in one frame must still add up in log space to a finite, exact total.
    prim = synthetic_primitive("wide", 200, seed=22)
    clf = Classifier(prim, n=2, cache_dir=cache, **SMALL)
    good = performance(prim, prim.exemplar_adverbs[4], 10)
    assert clf.batch(good).decision.all()
    bad = good.copy()
    bad[:, 0] = 9.0  # DOF 0 never there: every later variable of the frame is uniform
    r = clf.batch(bad)
    assert np.isfinite(r.log_likelihood_ratio).all()
    assert r.log_likelihood_ratio[0] == pytest.approx(LOG_FLOOR - clf.log_uniform, abs=1e-6)
    assert not r.decision.any()
