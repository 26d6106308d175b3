"""The human_strikes segments: committed files valid, reproducible by the documented method, and
the dataset built from them labels exactly their frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shared.evaluation import strikes
from shared.evaluation.datasets import HUMAN_STRIKES_DIR, load_dataset
from shared.evaluation.labels import NONE
from shared.mocap.segments import SegmentFile
from tests.conftest import mocap_path


def test_committed_segment_files_are_valid_and_name_hands_and_actors():
    files = sorted(HUMAN_STRIKES_DIR.glob("*.json"))
    assert {p.stem for p in files} == {Path(c.file).stem for c in strikes.CLIPS}
    for path in files:
        spec = SegmentFile.load(path)
        assert spec.name == "punch" and spec.actor and spec.method.startswith("shared/evaluation/strikes.py")
        assert len(spec.segments) >= 2
        for seg in spec.segments:
            assert seg.hand in ("left", "right") and seg.mirror == (seg.hand == "left")
            assert spec.hand(seg) == seg.hand and seg.end > seg.start
    hands = {SegmentFile.load(HUMAN_STRIKES_DIR / "dataset-1_punch_normal_001.json").segments[0].hand,
             SegmentFile.load(HUMAN_STRIKES_DIR / "dataset-1_punch_normal_002.json").segments[0].hand}
    assert hands == {"left", "right"}  # _001 is the left-hand clip, _002 the right-hand one


def test_the_method_reproduces_the_committed_segments(capsys):
    mocap_root = mocap_path()
    assert strikes.main(["--check", "--mocap-root", str(mocap_root)]) == 0, capsys.readouterr().err


def test_human_strikes_labels_exactly_the_segment_frames(tmp_path):
    mocap_root = mocap_path()
    ds = load_dataset("human_strikes", quick=True, mocap_root=mocap_root, cache_dir=tmp_path)
    assert {c.name for c in ds.clips} == {"dataset-1_punch_normal_002", "02_05"}
    for clip in ds.clips:
        spec = SegmentFile.load(HUMAN_STRIKES_DIR / f"{clip.name}.json")
        assert clip.actor == spec.actor and len(clip.movements) == len(spec.segments)
        expected = sum(s.end - s.start + 1 for s in spec.segments)
        assert (clip.labels == "punch").sum() == expected and set(np.unique(clip.labels)) == {NONE, "punch"}
        assert all(m.hand == "right" for m in clip.movements)
