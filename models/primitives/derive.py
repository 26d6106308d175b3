"""Derive the primitives the robot performs from primitives fitted on human motion (``ares fit``).

Today: ``segments/punch.primitive.json`` (the human's right straight punch) → ``punch.json`` (the
robot's, starting at the guard, ending where the human's fist ended; see
``shared/mocap/performable.py``). Deterministic; rerun after refitting the human primitive
(e.g. from more actors); ``--check`` regenerates in memory and exits 1 if the committed file is stale.

Run: ``.venv/bin/python models/primitives/derive.py [--check]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
if str(REPO) not in sys.path:  # run as a plain script from anywhere
    sys.path.insert(0, str(REPO))

from shared.control.posture import Posture  # noqa: E402
from shared.jsonmodel import write_or_check  # noqa: E402
from shared.mocap.performable import derive_performable  # noqa: E402
from shared.primitive import Primitive  # noqa: E402

#: robot primitive file ← human-fitted primitive file (relative to this directory)
DERIVED = {"punch.json": "segments/punch.primitive.json"}


def build(log=print) -> dict[str, Primitive]:
    from shared.robot import Robot

    robot = Robot.load()
    guard = Posture.load(HERE / "guard.json")
    return {out: derive_performable(Primitive.load(HERE / src), guard, robot, log=log)[0] for out, src in DERIVED.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if a committed file is not what this script makes (trajectories within 1e-6 rad, "
                             "adverbs, durations and metadata exactly)")
    parser.add_argument("--output", type=Path, default=HERE)
    args = parser.parse_args(argv)
    files = {name: p.to_json() for name, p in build().items()}
    return write_or_check(files, args.output, "models/primitives/derive.py", args.check, differences)


def differences(name: str, new_text: str, committed: Path) -> list[str]:
    """Why a committed file is not what this script makes, in what matters (Primitive.differences:
    dense trajectories within 1e-6 rad, everything else exactly), so another CPU's BLAS rounding
    of the fit's coefficients is not a difference."""
    return Primitive.from_json(new_text, origin=name).differences(Primitive.load(committed))


if __name__ == "__main__":
    sys.exit(main())
