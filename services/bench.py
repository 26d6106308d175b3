"""``ares bench [--quick] [NAME ...]``: run benchmark scripts under benchmarks/ and print each one's JSON figures.

Run: ``ares bench core recognition``  (no names: every benchmark) · ``ares bench --quick`` (smoke run)
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import ConfigError, load_config

BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"


def available() -> list[str]:
    return sorted(p.stem for p in BENCH_DIR.glob("*.py") if not p.stem.startswith("_"))


@dataclass
class BenchConfig:
    __doc__ = f"""Run the benchmarks and print their figures against the targets, as one JSON object.

    Each script in benchmarks/ prints one JSON object as its last line; its docstring says what
    every key means. Speed figures depend on how busy the machine is: report the load average
    (cat /proc/loadavg) beside them.
    Available: {", ".join(available())}.

    examples:
      ares bench                       # every benchmark (minutes)
      ares bench core recognition
      ares bench --quick               # a smoke run of each (what the test suite runs)
    """

    names: list[str] = field(default_factory=list, metadata={
        "help": "benchmarks to run (default: all)", "positional": True, "nargs": "*", "metavar": "NAME"})
    quick: bool = field(default=False, metadata={"help": "a short smoke run of each benchmark, not a figure"})

    def __post_init__(self) -> None:
        unknown = [n for n in self.names if n not in available()]
        if unknown:
            raise ConfigError(f"no benchmark {', '.join(map(repr, unknown))} in {BENCH_DIR} "
                              f"(available: {', '.join(available())})")


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(BenchConfig, argv, prog="ares bench")
    scripts = [BENCH_DIR / f"{n}.py" for n in cfg.names or available()]
    results, status = {}, 0
    for script in scripts:
        print(f"ares bench: running {script.stem} …", file=sys.stderr, flush=True)
        proc = subprocess.run([sys.executable, str(script), *(["--quick"] if cfg.quick else [])],
                              capture_output=True, text=True)
        sys.stderr.write(proc.stderr)
        lines = [ln for ln in proc.stdout.strip().splitlines() if ln.strip()]
        try:
            results[script.stem] = json.loads(lines[-1])
        except (IndexError, json.JSONDecodeError):
            results[script.stem] = {"error": f"exit {proc.returncode}, no JSON on the last line"}
            status = 1
    print(json.dumps(results, indent=1))
    return status
