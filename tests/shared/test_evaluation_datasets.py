"""The evaluation's datasets: the ares set over the real bus (lockstep, deterministic, cached) and
the human clips (retargeted at their own rate, labelled, cached)."""

from __future__ import annotations

import numpy as np
import pytest

from shared import ares
from shared.evaluation import ares_dataset
from shared.evaluation.ares_dataset import AresSpec, generate, plan_requests
from shared.evaluation.cache import entry_path
from shared.evaluation.datasets import (DatasetError, load_ares, load_dataset,
                                        negatives, resolve_mocap_root)
from shared.evaluation.labels import NONE
from shared.mocap import read_motion
from shared.primitive import PRIMITIVES_DIR, Primitive
from tests.conftest import mocap_path


def test_the_plan_is_seeded_and_inside_the_exemplar_ranges():
    spec = AresSpec(seed=11, movements=60, rest_range_s=(0.2, 0.9))
    plan = plan_requests(spec)
    assert [r.model_dump() for r in plan] == [r.model_dump() for r in plan_requests(spec)]
    assert plan_requests(AresSpec(seed=12, movements=60))[0].model_dump() != plan[0].model_dump()
    assert {r.primitive for r in plan} == set(ares_dataset.DEFAULT_PRIMITIVES)
    for r in plan:
        p = Primitive.load(PRIMITIVES_DIR / f"{r.primitive}.json")
        lo, hi = p.exemplar_adverbs.min(axis=0), p.exemplar_adverbs.max(axis=0)
        assert np.all(lo - 1e-12 <= r.params) and np.all(np.array(r.params) <= hi + 1e-12)
        assert p.durations.min() - 1e-4 <= r.duration_s <= p.durations.max() + 1e-4
        assert 0.2 <= r.rest_s <= 0.9
    with pytest.raises(ValueError):
        AresSpec(movements=0)


@pytest.mark.slow
def test_ares_set_over_the_bus_is_deterministic_labelled_and_cached(tmp_path):
    spec = AresSpec(seed=5, movements=3, rest_range_s=(0.2, 0.6))
    first = load_ares(spec, cache_dir=tmp_path)  # generated: controller + lockstep simulator processes
    assert entry_path(tmp_path, "ares", first.info["key"]).is_file()
    again = load_ares(spec, cache_dir=tmp_path)  # from the cache
    assert np.array_equal(again.frames, first.frames)
    rerun = generate(spec)  # a second run over the bus, same seed: bit-identical
    assert np.array_equal(rerun.frames, first.frames) and np.array_equal(rerun.times, first.times)
    assert np.array_equal(rerun.labels, first.labels)

    clip = first.clips[0]
    plan = plan_requests(spec)
    assert [m.label for m in clip.movements] == [r.primitive for r in plan] and all(m.completed for m in clip.movements)
    assert clip.frames.shape == (len(clip.times), ares.DOF_COUNT)
    assert np.allclose(np.diff(clip.times), 0.01)  # every tick, nothing lost
    # each movement lasts its requested duration (to a tick) and its frames carry its label
    for m, r in zip(clip.movements, plan):
        assert r.duration_s - 1e-6 <= m.end - m.start <= r.duration_s + 0.01 + 1e-6
        inside = (clip.times >= m.start - 1e-6) & (clip.times <= m.end + 1e-6)
        assert (clip.labels[inside] == r.primitive).all()
    assert (clip.labels == NONE).sum() == len(clip.labels) - sum(
        ((clip.times >= m.start - 1e-6) & (clip.times <= m.end + 1e-6)).sum() for m in clip.movements)
    # the first frame is the guard (the controller's first posture_achieved), the robot really moved
    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    guard = np.array([jab.precondition.joints[d] for d in jab.dofs])
    cols = [ares.DOF_NAMES.index(d) for d in jab.dofs]
    assert np.abs(clip.frames[0, cols] - guard).max() < 0.05
    assert np.ptp(clip.frames[:, cols], axis=0).max() > 0.5
    # rests at the guard as planned: the first movement starts rest_s after the start
    assert abs(clip.movements[0].start - clip.times[0] - plan[0].rest_s) < 1e-6  # rests are whole ticks
    assert first.info["lockstep_timeouts"] == 0 and first.info["sim_speed"] > 0


def test_human_clips_keep_their_rate_and_are_all_none(tmp_path):
    mocap_root = mocap_path()
    ds = load_dataset("mocap", quick=True, mocap_root=mocap_root, cache_dir=tmp_path)
    assert [c.name for c in ds.clips] == ["02_03", "09_06"]
    for clip in ds.clips:
        motion = read_motion(clip.source)
        assert len(clip) == motion.frame_count and np.allclose(np.diff(clip.times), 1 / 120)
        assert (clip.labels == NONE).all() and clip.actor == "cmu-" + clip.name.split("_")[0]
        assert np.isfinite(clip.frames).all() and np.abs(clip.frames).max() < 2 * np.pi
    cached = load_dataset("mocap", quick=True, mocap_root=mocap_root, cache_dir=tmp_path)
    assert np.array_equal(cached.frames, ds.frames)
    anim = negatives("mine", str(mocap_root / "bandai-namco-1" / "dataset-1_bow_*_001.bvh"), cache_dir=tmp_path)
    assert len(anim.clips) == 15 and np.allclose(np.diff(anim.clips[0].times), 1 / 30, atol=1e-6)
    assert anim.frame_count == anim.frames.shape[0] == anim.labels.shape[0]
    noisy = ds.with_noise(1.0, seed=2)
    noise = noisy.frames - ds.frames
    assert abs(np.degrees(noise.std()) - 1.0) < 0.05 and np.array_equal(noisy.with_noise(0.5).frames.shape, ds.frames.shape)
    assert np.array_equal(ds.with_noise(1.0, seed=2).frames, noisy.frames)


def test_a_missing_mocap_folder_is_one_clear_error(tmp_path):
    with pytest.raises(DatasetError, match=r"mocap folder .*nowhere not found: pass --mocap-root"):
        resolve_mocap_root(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="unknown dataset 'kata'"):
        load_dataset("kata", mocap_root=tmp_path)
    with pytest.raises(DatasetError, match="no .bvh or .amc files match"):
        negatives("none", str(tmp_path / "*.bvh"))


def test_the_ares_run_needs_every_frame_from_the_guard_on_and_none_before():
    """A frame lost before the guard is achieved is not data (a fresh clone's CI lost seq 0 once, the
    controller having answered it before this process's subscription reached the simulator); a
    frame lost after it is a hole, and the run fails naming it."""
    from types import SimpleNamespace

    from shared.evaluation.ares_dataset import GenerationError, _assemble
    from shared.messages import ControllerEvent, ServiceStats

    def run(kept: range) -> object:
        states = {k: (k / 100.0, np.zeros(ares.DOF_COUNT)) for k in kept}
        rec = SimpleNamespace(states=states, events=[ControllerEvent(kind="posture_achieved", sim_time=0.05)],
                              sim_stats=ServiceStats(service="simulator", instance="eval-sim", wall_time=0.0, uptime_s=1.0))
        return _assemble(rec, [], SimpleNamespace(rate_hz=100.0), end_time=0.2, wall_s=1.0)

    out = run(range(1, 21))  # seq 0 lost, before the guard (seq 5)
    assert out.times[0] == pytest.approx(0.05) and len(out.times) == 16
    with pytest.raises(GenerationError, match=r"seq \[7\]"):
        run([k for k in range(21) if k != 7])
