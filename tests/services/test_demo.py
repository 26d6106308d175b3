"""`ares demo` end to end: every service as a real process on one router (the README's main command)."""

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO, free_port

MOCAP = REPO.parent / "shared" / "mocap" / "bandai-namco-1" / "dataset-1_punch_normal_002.bvh"


def test_demo_runs_every_service_and_recognizes_what_it_performs(tmp_path: Path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "services.demo", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--out", str(out),
         "--mocap", str(MOCAP)],
        cwd=REPO, capture_output=True, text=True, timeout=400,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [m["primitive"] for m in summary["movements"]] == ["jab", "hook", "elbow", "shield", "uppercut"]
    for movement in summary["movements"]:
        assert movement["ended"] == "finished"
        # The classifier of the performed primitive recognizes most of the movement's frames.
        assert movement["recognized_fraction"][movement["primitive"]] >= 0.5, movement
    assert set(summary["exit_codes"].values()) == {0}
    assert summary["mocap"]["exit_code"] == 0 and min(summary["mocap"]["frames_classified"].values()) > 100
    assert {"demo.mcap", "demo.rrd"} <= set(summary["files"])
    assert (out / "demo.mcap").stat().st_size > 10_000
