"""Every benchmark runs in ``--quick`` mode and prints, as its last line, one JSON object whose keys
are exactly the ones its docstring documents, so no benchmark (or its documentation) can rot.

No speed is asserted here: the figures of a quick run on a shared machine mean nothing.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, mocap_path

pytestmark = pytest.mark.slow
BENCHMARKS = sorted(p.stem for p in (REPO / "benchmarks").glob("*.py") if not p.stem.startswith("_"))
KEY = re.compile(r"``([^`]+)``")


def documented_keys(script: Path) -> tuple[set[str], set[str]]:
    """From the docstring's "Keys of the JSON object" list: (keys each bullet opens with, before its
    first colon, which must be top-level keys; every name in double backticks in the section)."""
    doc = ast.get_docstring(ast.parse(script.read_text()))
    assert doc and "Keys of the JSON object" in doc, f"{script.name}: the docstring must list the JSON keys"
    section = doc.split("Keys of the JSON object", 1)[1].split("\nRun:", 1)[0]
    bullets = re.split(r"\n\* ", section)[1:]
    assert bullets, f"{script.name}: no '* ``key``: meaning' bullets in the keys section"
    heads = {k for b in bullets for k in KEY.findall(b.split(":", 1)[0])}
    return heads, set(KEY.findall(section))


def reject_constant(name: str):
    raise ValueError(f"not JSON: {name}")


def test_every_benchmark_is_covered():
    assert set(BENCHMARKS) == {"bus_integrity", "classifier_service", "classifier_with_recorder", "controller", "core",
                               "fit_regularization", "fuzz", "mocap", "prediction", "recognition", "recorder",
                               "simulator", "soak"}


# Shorter still than --quick where a benchmark's length is a flag: the smoke test checks that the
# whole path runs and prints the documented keys, not the figures. The soak's --quick is 60 s of
# twice the rated load plus a settle of its queues; 20 s (its 15 s warm-up, then the end window)
# at 6 streams runs every part of it.
SMOKE_ARGS = {"soak": ["--duration-s", "20", "--streams", "6"]}


@pytest.mark.parametrize("name", BENCHMARKS)
def test_quick_run_prints_the_documented_json(name):
    script = REPO / "benchmarks" / f"{name}.py"
    if name in ("mocap", "prediction"):
        mocap_path()  # a clear failure if the mocap folder is missing
    proc = subprocess.run([sys.executable, str(script), "--quick", *SMOKE_ARGS.get(name, [])], cwd=REPO,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    last = proc.stdout.strip().splitlines()[-1]
    result = json.loads(last, parse_constant=reject_constant)  # strict JSON: no NaN or Infinity
    assert isinstance(result, dict) and result["benchmark"] == name and result["quick"] is True, last
    heads, mentioned = documented_keys(script)
    assert heads <= set(result), f"documented but not printed: {sorted(heads - set(result))}"
    assert set(result) <= mentioned, f"printed but not documented: {sorted(set(result) - mentioned)}"
