"""``ares eval --quick`` end to end: the ares set generated over the real bus (controller and
lockstep simulator processes), the human clips, every registered model, the DTW baseline; the
report's structure (the JSON contract of issue 16) and its files."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from shared.recognition.recognizer import MODELS
from tests.conftest import REPO, mocap_path

DATASETS = ("ares", "animations", "mocap", "human_strikes")


def _fraction(x) -> bool:
    return isinstance(x, float) and 0.0 <= x <= 1.0


@pytest.mark.slow
def test_quick_eval_over_the_bus_writes_the_contract(tmp_path):
    root = mocap_path()
    out = tmp_path / "eval"
    proc = subprocess.run([sys.executable, "-m", "services.eval", "--quick", "--json", "--no-progress",
                           "--cache-dir", str(tmp_path / "cache"), "--out-dir", str(out), "--mocap-root", str(root)],
                          cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [json.loads(x) for x in proc.stdout.strip().splitlines()]
    assert [r["model"] for r in lines] == sorted(MODELS)
    report = lines[-1]
    assert set(report["datasets"]) == set(DATASETS)
    for name, d in report["datasets"].items():
        assert isinstance(d["frames"], int) and d["frames"] > 0, name
        assert set(d["accuracy"]) == {"n=1", "n=2", "n=4"} and all(_fraction(v) for v in d["accuracy"].values())
        assert _fraction(d["accuracy_after_onset"]["n=2"])
        for c, v in d["per_classifier"].items():
            assert v["recall"] is None or _fraction(v["recall"]), (name, c)
            assert _fraction(v["fp_rate"]), (name, c)
        assert set(d["latency_ms"]) >= {"median", "p90"}
    assert set(report["datasets"]["ares"]["per_classifier"]) == {"jab", "hook", "elbow", "shield", "uppercut"}
    assert "punch" in report["datasets"]["human_strikes"]["per_classifier"]
    assert report["datasets"]["human_strikes"]["per_classifier"]["punch"]["recall"] is not None
    ares_lat = report["datasets"]["ares"]["latency_ms"]
    assert ares_lat["movements"] == 6 and (ares_lat["median"] is None or ares_lat["median"] >= 0)
    assert set(report["noise"]) == {"0.5", "1.0", "2.0"}
    for v in report["noise"].values():
        assert all(_fraction(v[k]) for k in ("accuracy", "accuracy_after_onset", "recall", "fp_rate"))
    assert _fraction(report["baseline_dtw"]["accuracy"]) and report["baseline_dtw"]["us_per_frame"] > 0
    assert report["paper"] == {"ares": 0.9661, "animations": 0.9994, "mocap": 0.9997}
    # the files: one run folder with the report and the plots
    (run,) = list(out.iterdir())
    top = json.loads((run / "report.json").read_text())
    assert (top if len(MODELS) == 1 else top["models"][-1])["datasets"]["ares"]["frames"] == report["datasets"]["ares"]["frames"]
    md = (run / "report.md").read_text()
    assert "96.61 %" in md and "paper n=2" in md
    pngs = sorted(p.name for p in (run / "paper").glob("*.png"))
    assert pngs == ["accuracy_vs_n.png", "accuracy_vs_noise.png", "confusion_ares.png", "probability_ares.png",
                    "probability_human_strikes.png"]
    assert all((run / "paper" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
