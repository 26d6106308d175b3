"""Generate ``models/robots/ares.xml``: Ares, the 132-DOF MuJoCo humanoid of the paper (§IV).

The model is described compactly below (segment lengths, masses, joint limits); this script turns
it into MJCF. Servo gains are derived from the compiled model (a first pass compiles the model
without actuators, reads each DOF's effective inertia from the mass matrix at the zero pose and
sets kp = I·ω², kv = 2·ζ·I·ω), so the committed XML is a pure function of this file and the MuJoCo
version. A test regenerates it and checks the committed file agrees.

Conventions (everyone codes against them; see docs/robot-sim.md):
- zero pose = T-pose, standing, facing +x, z up, left = +y, arms straight out along ±y, palms down;
- every body frame is world-aligned at the zero pose and each joint is three hinges about the
  body's x, y, z axes in that order, so R_rel = Rx(qx) @ Ry(qy) @ Rz(qz);
- the pelvis is fixed to the world at z = 1.0 m (``shared.robot`` adds a free joint on request).

Run: ``.venv/bin/python models/robots/generate_ares.py`` (``--check`` exits 1 if the file is stale)
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
if str(REPO) not in sys.path:  # run as a plain script from anywhere
    sys.path.insert(0, str(REPO))

from shared import ares  # noqa: E402

OUTPUT = HERE / "ares.xml"

# ----------------------------------------------------------------------------- the description
PELVIS_Z = 1.0
TIMESTEP = 0.01
SERVO_HZ = 8.0  # servo natural frequency (critically damped heavy axes settle in ~0.12 s)
SERVO_ZETA = 1.0  # critically damped
ARMATURE = 0.002  # rotor inertia per hinge (kg·m²): keeps the light finger/toe DOFs well conditioned
MASS_KG = 75.0

# Spine: 24 joints from just above the pelvis to the base of the neck, 2 cm apart.
SPINE_Z0, SPINE_DZ = 1.02, 0.02
NECK_Z = SPINE_Z0 + 24 * SPINE_DZ  # 1.50
CHEST_Z = 1.30  # the "chest" site: mid-thorax on the midline, at mid-sternum height
CHEST_SLICE = int(round((CHEST_Z - SPINE_Z0) / SPINE_DZ))  # spine_15, whose joint is at 1.30 m
# Torso cross-section (z, half-width along y, half-depth along x), interpolated linearly.
TORSO_PROFILE = ((1.02, 0.150, 0.100), (1.12, 0.130, 0.095), (1.30, 0.150, 0.110),
                 (1.42, 0.140, 0.095), (1.50, 0.090, 0.060))

# Segment masses (kg) after de Leva (1996), adult male, scaled to 75 kg.
MASS = {
    "pelvis": 8.4, "spine_total": 23.0, "clavicle": 0.6, "neck": 1.0, "head": 4.2,
    "shoulder": 2.03, "elbow": 1.22, "wrist": 0.30, "fingers": 0.16,
    "hip": 10.62, "knee": 3.25, "ankle": 0.85, "toes": 0.18,
}


def deg(lo: float, hi: float) -> tuple[float, float]:
    return (math.radians(lo), math.radians(hi))


# Joint limits of the LEFT side (and the midline), degrees, per hinge (x, y, z), in the Euler
# parametrization above. Axis meanings at the zero pose, left side:
#   clavicle  x+ elevation, y axial, z+ retraction      shoulder x+ raise arm, y humeral twist, z- swing forward
#   elbow     z- flexion (forearm swings forward), y pronation/supination, x ≈ locked
#   wrist     x+ extension, x- flexion, z- radial deviation   fingers x- curl (fist)
#   hip       y- flexion, x+ abduction, z+ external rotation  knee y+ flexion
#   ankle     y+ plantarflexion, x- inversion                 toes y+ flexion
# The right side is the mirror image through the x-z plane: x and z ranges negate, y stays.
LIMITS_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    # whole-spine range (lateral bend, flexion/extension, axial twist), shared by 24 joints
    "spine": ((-40, 40), (-30, 80), (-45, 45)),
    "neck": ((-40, 40), (-50, 45), (-50, 50)),
    "head": ((-15, 15), (-25, 20), (-35, 35)),
    "clavicle": ((-10, 40), (-30, 30), (-30, 25)),
    "shoulder": ((-100, 92), (-90, 90), (-130, 45)),
    "elbow": ((-5, 5), (-90, 90), (-150, 5)),
    "wrist": ((-80, 70), (-15, 15), (-20, 35)),
    "fingers": ((-100, 30), (-10, 10), (-15, 15)),
    "hip": ((-30, 45), (-120, 30), (-40, 45)),
    "knee": ((-5, 5), (-5, 150), (-30, 30)),
    "ankle": ((-35, 15), (-20, 50), (-20, 20)),
    "toes": ((-5, 5), (-60, 40), (-10, 10)),
}

# Collision groups (contype / conaffinity bits). A pair collides if either's contype meets the
# other's conaffinity. Core (torso, head, legs) never collides with itself (the 24 stacked spine
# slices touch by construction); each arm collides with the core and with the other arm, which
# is what free-space strikes can hit; an arm never collides with itself (its joint limits keep the
# forearm off the upper arm); the clavicles sit inside the torso and do not collide at all.
CORE, LEFT_ARM, RIGHT_ARM = 1, 2, 4
COLLISION = {"core": (CORE, LEFT_ARM | RIGHT_ARM), "l": (LEFT_ARM, CORE | RIGHT_ARM),
             "r": (RIGHT_ARM, CORE | LEFT_ARM), "none": (0, 0)}
RGBA = {"core": "0.62 0.66 0.72 1", "l": "0.30 0.55 0.85 1", "r": "0.85 0.35 0.30 1",
        "none": "0.50 0.50 0.50 1", "head": "0.85 0.75 0.65 1"}


@dataclass
class Geom:
    type: str
    mass: float
    size: tuple[float, ...] = ()
    pos: tuple[float, float, float] | None = None
    fromto: tuple[float, ...] | None = None
    group: str = "core"
    rgba: str | None = None


@dataclass
class Body:
    name: str  # the joint's name (body and joint share it); "pelvis" has no joint
    pos: tuple[float, float, float]
    geoms: list[Geom] = field(default_factory=list)
    sites: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    children: list[Body] = field(default_factory=list)
    limits: tuple[tuple[float, float], ...] | None = None  # radians per hinge; None = no joint


def mirror(v: tuple[float, ...]) -> tuple[float, ...]:
    """Reflect a position (or fromto pair) through the x-z plane (y -> -y)."""
    return tuple(-c if i % 3 == 1 else c for i, c in enumerate(v))


def side_limits(part: str, side: str) -> tuple[tuple[float, float], ...]:
    (xl, xh), (yl, yh), (zl, zh) = LIMITS_DEG[part]
    if side == "r":  # mirror through x-z: rotations about x and z change sign
        xl, xh, zl, zh = -xh, -xl, -zh, -zl
    return (deg(xl, xh), deg(yl, yh), deg(zl, zh))


def torso_section(z: float) -> tuple[float, float]:
    pts = TORSO_PROFILE
    for (z0, w0, d0), (z1, w1, d1) in zip(pts, pts[1:]):
        if z0 <= z <= z1:
            a = (z - z0) / (z1 - z0)
            return w0 + a * (w1 - w0), d0 + a * (d1 - d0)
    raise ValueError(f"z={z} outside the torso profile")


def arm(side: str) -> Body:
    m = (lambda v: v) if side == "l" else mirror

    def limb(part, pos, geoms, sites=None, children=None):
        return Body(f"{side}_{part}", m(pos), geoms, {f"{side}_{k}": m(v) for k, v in (sites or {}).items()},
                    children or [], side_limits(part, side))

    fingers = limb("fingers", (0, 0.095, 0), [Geom("box", MASS["fingers"], (0.040, 0.040, 0.012), m((0, 0.040, 0)), group=side)])
    # The fist site is at the knuckles (8 cm from the wrist, in the hand body), so where a fist
    # lands does not depend on how the finger unit is curled.
    wrist = limb("wrist", (0, 0.26, 0), [Geom("box", MASS["wrist"], (0.042, 0.045, 0.015), m((0, 0.045, 0)), group=side)],
                 {"fist": (0, 0.08, 0)}, [fingers])
    elbow = limb("elbow", (0, 0.30, 0), [Geom("capsule", MASS["elbow"], (0.037,), fromto=m((0, 0.03, 0, 0, 0.23, 0)), group=side)],
                 {"elbow": (0, 0, 0), "forearm": (0, 0.13, 0)}, [wrist])
    shoulder = limb("shoulder", (-0.04, 0.18, 0), [Geom("capsule", MASS["shoulder"], (0.040,), fromto=m((0, 0.045, 0, 0, 0.26, 0)), group=side)],
                    children=[elbow])
    clav = limb("clavicle", (0.04, 0.02, -0.03), [Geom("capsule", MASS["clavicle"], (0.025,), fromto=m((0, 0, 0, -0.04, 0.18, 0)), group="none")],
                children=[shoulder])
    return clav


def leg(side: str) -> Body:
    m = (lambda v: v) if side == "l" else mirror

    def limb(part, pos, geoms, children=None):
        return Body(f"{side}_{part}", m(pos), geoms, {}, children or [], side_limits(part, side))

    toes = limb("toes", (0.14, 0, -0.06), [Geom("box", MASS["toes"], (0.030, 0.045, 0.015), (0.03, 0, -0.005))])
    ankle = limb("ankle", (0, 0, -0.40), [Geom("box", MASS["ankle"], (0.100, 0.045, 0.035), (0.04, 0, -0.045))], [toes])
    knee = limb("knee", (0, 0, -0.44), [Geom("capsule", MASS["knee"], (0.045,), fromto=(0, 0, -0.04, 0, 0, -0.36))], [ankle])
    return limb("hip", (0, 0.09, -0.08), [Geom("capsule", MASS["hip"], (0.065,), fromto=(0, 0, -0.06, 0, 0, -0.38))], [knee])


def build_tree() -> Body:
    spine_lim = tuple((lo / 24, hi / 24) for lo, hi in (deg(*r) for r in LIMITS_DEG["spine"]))
    # slice volumes decide how the spine's mass is shared out
    sections = [torso_section(SPINE_Z0 + (i + 0.5) * SPINE_DZ) for i in range(24)]
    volumes = [w * d for w, d in sections]
    head = Body("head", (0, 0, 0.10), [Geom("ellipsoid", MASS["head"], (0.10, 0.08, 0.11), (0.02, 0, 0.09), rgba=RGBA["head"])],
                {"head": (0.02, 0, 0.09)}, [], tuple(deg(*r) for r in LIMITS_DEG["head"]))
    neck = Body("neck", (0, 0, 0.02), [Geom("capsule", MASS["neck"], (0.05,), fromto=(0, 0, 0, 0, 0, 0.09))],
                {}, [head], tuple(deg(*r) for r in LIMITS_DEG["neck"]))
    root = Body("pelvis", (0, 0, PELVIS_Z), [Geom("box", MASS["pelvis"], (0.10, 0.16, 0.07), (0, 0, -0.03))],
                {}, [])
    chain = root
    for i in range(24):
        w, d = sections[i]
        z = SPINE_Z0 + i * SPINE_DZ
        body = Body(ares.SPINE[i], (0, 0, SPINE_Z0 - PELVIS_Z if i == 0 else SPINE_DZ),
                    [Geom("box", MASS["spine_total"] * volumes[i] / sum(volumes), (d, w, SPINE_DZ / 2), (0, 0, SPINE_DZ / 2))],
                    {}, [], spine_lim)
        if i == CHEST_SLICE:
            body.sites["chest"] = (0, 0, CHEST_Z - z)
        chain.children.append(body)
        chain = body
    chain.children += [neck, arm("l"), arm("r")]
    # Legs after the spine so MuJoCo's depth-first body order gives qpos in shared.ares order.
    root.children += [leg("l"), leg("r")]
    return root


# ----------------------------------------------------------------------------- MJCF writing
def fmt(*values: float) -> str:
    return " ".join(f"{0.0 if abs(v) < 1e-12 else v:.6g}" for v in values)


def _body_xml(parent: ET.Element, body: Body, gains: dict[str, tuple[float, float]] | None) -> None:
    el = ET.SubElement(parent, "body", name=body.name, pos=fmt(*body.pos), gravcomp="1")
    if body.limits is not None:
        for axis, (lo, hi) in zip(ares.AXES, body.limits):
            vec = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}[axis]
            ET.SubElement(el, "joint", name=f"{body.name}_{axis}", axis=vec, range=fmt(lo, hi))
    for i, g in enumerate(body.geoms):
        contype, conaff = COLLISION[g.group]
        attrs = {"name": f"{body.name}_geom{i}" if i else body.name, "type": g.type, "size": fmt(*g.size),
                 "mass": fmt(g.mass), "contype": str(contype), "conaffinity": str(conaff),
                 "rgba": g.rgba or RGBA[g.group]}
        if g.fromto is not None:
            attrs["fromto"] = fmt(*g.fromto)
        if g.pos is not None:
            attrs["pos"] = fmt(*g.pos)
        ET.SubElement(el, "geom", attrs)
    for name, pos in body.sites.items():
        ET.SubElement(el, "site", name=name, pos=fmt(*pos), size="0.015", rgba="1 0.8 0 1")
    for child in body.children:
        _body_xml(el, child, gains)


def build_xml(gains: dict[str, tuple[float, float]] | None = None) -> str:
    """The MJCF text; without ``gains`` no actuators are written (first pass, to measure inertia)."""
    root = ET.Element("mujoco", model="ares")
    root.append(ET.Comment(" GENERATED by models/robots/generate_ares.py: edit that script, not this file. "))
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", timestep=fmt(TIMESTEP), integrator="implicitfast")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "joint", type="hinge", armature=fmt(ARMATURE), limited="true")
    ET.SubElement(default, "geom", condim="3", friction="0.8 0.02 0.01")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="key", pos="2 -2 4", dir="-1 1 -2", directional="true")
    _body_xml(world, build_tree(), gains)
    if gains is not None:
        acts = ET.SubElement(root, "actuator")
        lims = dof_limits()
        for name in ares.DOF_NAMES:
            kp, kv = gains[name]
            ET.SubElement(acts, "position", name=name, joint=name, kp=fmt(kp), kv=fmt(kv),
                          ctrlrange=fmt(*lims[name]))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def dof_limits() -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}

    def walk(b: Body) -> None:
        if b.limits is not None:
            for axis, lim in zip(ares.AXES, b.limits):
                out[f"{b.name}_{axis}"] = lim
        for c in b.children:
            walk(c)

    walk(build_tree())
    return out


def servo_gains() -> dict[str, tuple[float, float]]:
    """kp = I·ω², kv = 2ζ·I·ω per DOF, I = the mass-matrix diagonal at the zero pose (3 sig. digits)."""
    import mujoco
    import numpy as np

    model = mujoco.MjModel.from_xml_string(build_xml(None))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    w = 2 * math.pi * SERVO_HZ
    diag = {name: full[model.joint(name).dofadr[0], model.joint(name).dofadr[0]] for name in ares.DOF_NAMES}
    gains = {}
    for joint in ares.JOINTS:
        # One inertia per joint (its largest axis): a light axis, e.g. the humeral twist, then gets
        # the same stiffness as its heavy siblings; it is overdamped (settles with time constant
        # 2ζ/ω ≈ 50 ms) instead of being thrown about by their coupling torques.
        inertia = max(diag[f"{joint}_{a}"] for a in ares.AXES)
        for a in ares.AXES:
            gains[f"{joint}_{a}"] = (float(f"{inertia * w * w:.3g}"), float(f"{2 * SERVO_ZETA * inertia * w:.3g}"))
    return gains


def generate() -> str:
    return build_xml(servo_gains())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the committed ares.xml is stale")
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    text = generate()
    if args.check:
        current = args.output.read_text() if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale: run models/robots/generate_ares.py", file=sys.stderr)
            return 1
        print(f"{args.output} is up to date")
        return 0
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
