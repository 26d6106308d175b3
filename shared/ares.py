"""Names of Ares's 44 three-axis joints and 132 DOF, in model order (paper §IV).

Every joint is three hinges about its body's local x, y and z axes, applied in that order
(x outermost). DOF names are ``{joint}_{axis}``, e.g. ``r_shoulder_y``.

Breakdown: 24 spine joints (72 DOF, ``spine_01`` at the pelvis up to ``spine_24``), neck (3),
head (3; the 44th joint, which the paper's list leaves out: it sums to 129 DOF), per arm
clavicle, shoulder, elbow, wrist, fingers (15), per leg hip, knee, ankle, toes (12).
"""

from __future__ import annotations

from shared.codec import LAYOUTS

ROBOT = "ares"
#: The robot's authored primitives (§IV; exemplars in models/primitives/), in the paper's order: the
#: vocabulary its controller, classifiers, demo and evaluation use unless told otherwise.
PRIMITIVES: tuple[str, ...] = ("jab", "hook", "elbow", "shield", "uppercut")
AXES = ("x", "y", "z")
SPINE = tuple(f"spine_{i:02d}" for i in range(1, 25))
HEAD = ("neck", "head")
ARM = ("clavicle", "shoulder", "elbow", "wrist", "fingers")
LEG = ("hip", "knee", "ankle", "toes")
SIDES = ("l", "r")

JOINTS: tuple[str, ...] = (
    SPINE
    + HEAD
    + tuple(f"{s}_{j}" for s in SIDES for j in ARM)
    + tuple(f"{s}_{j}" for s in SIDES for j in LEG)
)
DOF_NAMES: tuple[str, ...] = tuple(f"{j}_{a}" for j in JOINTS for a in AXES)
DOF_COUNT = len(DOF_NAMES)
LAYOUT_ID = LAYOUTS.register(DOF_NAMES, pin=True)

assert len(JOINTS) == 44 and DOF_COUNT == 132
