"""``ares bench [--quick] [NAME ...]``: run benchmark scripts under benchmarks/ and print each one's JSON figures.

Flags without a value (``--quick``) are passed to every script; each script's
docstring says what its keys mean.

Run: ``ares bench core recognition``  (no names: every benchmark) · ``ares bench --quick`` (smoke run)
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(argv or [])
    if args and args[0] in ("-h", "--help"):
        print(__doc__)
        print("available:", ", ".join(sorted(p.stem for p in BENCH_DIR.glob("*.py") if not p.stem.startswith("_"))))
        return 0
    flags = [a for a in args if a.startswith("-")]
    names = [a for a in args if not a.startswith("-")]
    scripts = [BENCH_DIR / f"{n}.py" for n in names] or sorted(p for p in BENCH_DIR.glob("*.py") if not p.stem.startswith("_"))
    results, status = {}, 0
    for script in scripts:
        if not script.exists():
            print(f"ares bench: no benchmark {script.stem!r} in {BENCH_DIR}", file=sys.stderr)
            return 2
        proc = subprocess.run([sys.executable, str(script), *flags], capture_output=True, text=True)
        sys.stderr.write(proc.stderr)
        lines = [ln for ln in proc.stdout.strip().splitlines() if ln.strip()]
        try:
            results[script.stem] = json.loads(lines[-1])
        except (IndexError, json.JSONDecodeError):
            results[script.stem] = {"error": f"exit {proc.returncode}, no JSON on the last line"}
            status = 1
    print(json.dumps(results, indent=1))
    return status
