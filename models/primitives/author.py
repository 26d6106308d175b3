"""Author the five primitives of §IV (jab, hook, elbow, shield, uppercut) and the guard posture.

Everything is computed, nothing hand-tuned per exemplar: the guard and every keyframe are IK
solutions on the Ares model (``shared.robot``) for task-space goals written below relative to
the shoulders; each exemplar is a minimum-jerk (bell-shaped speed) joint-space path from the
guard through an optional *via* keyframe (a quadratic Bézier through it at mid-path) to the
*strike* keyframe; the path is sampled, time-normalized and encoded with 25 RBFs
(``shared.rbf``), and saved as a ``shared.primitive.Primitive`` file. The script prints each
exemplar's RBF fit error and the effector error at its end. It is deterministic (no randomness)
and gives the same movements on any CPU: every IK solve must converge (AuthoringError names the
technique and target if one hits its cap), IK arithmetic does not go through BLAS, and every
threshold decision goes through ``shared.decisions``. ``--check`` regenerates in memory and
exits 1 if a committed file is a different movement (``Primitive.differences``: trajectories
within 1e-6 rad on a dense grid, durations, adverbs and metadata exactly); the coefficients
themselves differ in their noise between CPUs and are not compared.

Lead hand (orthodox stance): the LEFT arm throws the jab and the hook and raises the shield;
the RIGHT (rear) arm throws the uppercut and the elbow.

Run: ``.venv/bin/python models/primitives/author.py`` (``--check`` to verify the committed files,
``--only jab`` for the guard and one primitive)
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
if str(REPO) not in sys.path:  # run as a plain script from anywhere
    sys.path.insert(0, str(REPO))

from shared import ares, rbf  # noqa: E402
from shared.control.ik import ClearanceResiduals, IKResult, Task, solve_ik  # noqa: E402
from shared.control.posture import Posture  # noqa: E402
from shared.control.profiles import min_jerk  # noqa: E402
from shared.decisions import UnstableDecisionError, at_least, stable_round, unique_argmin  # noqa: E402
from shared.primitive import Adverb, Exemplar, Precondition, Primitive  # noqa: E402

K = rbf.DEFAULT_RBF_COUNT
SAMPLES = 101  # samples per exemplar trajectory (≥ K for the least-squares fit)
GUARD_TOLERANCE_RAD = 0.05  # ≈ 2.9°: servo tracking settles well inside this
DEPTH_MARGIN_M = 0.05  # requests may vary the strike depth (a fixed grid axis) by this much
SPINE_TWIST = ("spine_16_z", "spine_20_z", "spine_24_z")  # the "little spine" each primitive uses
ARM_DOFS = ("clavicle_x", "clavicle_z", "shoulder_x", "shoulder_y", "shoulder_z", "elbow_y", "elbow_z",
            "wrist_x", "wrist_z")
FINGER_CURL = 1.4  # rad: a closed fist (left fingers x-, right x+; see models/robots/generate_ares.py)
CLEARANCE_M = 0.02  # keyframes keep the arms this far from the body and from each other
ARM_PARTS = ("shoulder", "elbow", "wrist", "fingers")
# Every authoring IK solve must converge (stop on relative progress), never end at its cap: a
# capped solve depends on where its iterations happened to be (issue 11). Measured: ≤ 892
# linearizations for a keyframe (72 of them), 20 for the guard, 202 for the one path repair.
IK_ITERATIONS = 3000
REPAIR_WINDOW = (0.15, 0.85)  # repairs only where min-jerk progress s is inside this window


class AuthoringError(RuntimeError):
    """An authoring step that cannot give a reproducible result (names the technique and target)."""


def solve(what: str, robot, q0: np.ndarray, index: np.ndarray, tasks, **options) -> IKResult:
    """solve_ik with the authoring settings (no reach tolerance: stop on relative progress);
    raises AuthoringError if it hits its cap without converging."""
    result = solve_ik(robot, q0, index, tasks, limits=robot.limits, iterations=IK_ITERATIONS, tol_m=None, **options)
    if not result.converged:
        raise AuthoringError(f"{what}: IK did not converge in {result.iterations} iterations "
                             f"(objective {result.objective:.3e}, effector error {100 * result.error_m:.2f} cm)")
    return result


def side_dofs(side: str) -> list[str]:
    return [f"{side}_{d}" for d in ARM_DOFS]


def mirror(v) -> np.ndarray:
    """Right-side version of a left-side point (reflect y)."""
    v = np.array(v, dtype=np.float64)
    v[1] = -v[1]
    return v


# ------------------------------------------------------------------------------ the techniques
@dataclass(frozen=True)
class Technique:
    name: str
    side: str  # "l" or "r"
    effector: str  # site whose position the adverbs are
    description: str
    depth: float  # x of the target grid (m, world frame)
    lateral: tuple[float, float, float]  # y values of the grid, for the LEFT side (mirrored for r)
    heights: tuple[float, float, float]  # z values of the grid
    # goals as offsets from the target: extra tasks (site, offset, weight, axes) at the strike
    strike_tasks: tuple = ()
    # the via keyframe: effector offset from the target and extra tasks at the via, or None
    via_offset: tuple[float, float, float] | None = None
    via_tasks: tuple = ()
    straight_arm: bool = False  # regularize the strike toward a straight elbow (jab)
    extra: dict = field(default_factory=dict)


TECHNIQUES = (
    Technique("jab", "l", "l_fist", "lead-hand straight punch: the arm extends straight from the guard to the target",
              depth=0.56, lateral=(0.08, 0.16, 0.24), heights=(1.36, 1.47, 1.58), straight_arm=True),
    Technique("hook", "l", "l_fist", "lead hook: a horizontal arc with the elbow raised to fist height",
              depth=0.40, lateral=(-0.14, -0.04, 0.06), heights=(1.40, 1.50, 1.60),
              strike_tasks=(("l_elbow", (0.0, 0.0, -0.03), 0.05, (False, False, True)),),
              via_offset=(-0.10, 0.30, 0.0),
              via_tasks=(("l_elbow", (0.0, 0.0, -0.03), 0.05, (False, False, True)),)),
    Technique("uppercut", "r", "r_fist", "rear uppercut: the fist drops low, then rises in an arc under the target",
              depth=0.40, lateral=(0.14, 0.04, -0.06), heights=(1.40, 1.50, 1.60),
              strike_tasks=(("r_elbow", (-0.10, 0.0, -0.20), 0.05, (True, False, True)),),
              via_offset=(-0.15, -0.05, -0.32),
              via_tasks=(("r_elbow", (-0.10, 0.0, 0.05), 0.05, (True, False, True)),)),
    Technique("elbow", "r", "r_elbow", "rear elbow strike: the bent arm swings horizontally, elbow first",
              depth=0.23, lateral=(0.30, 0.24, 0.18), heights=(1.35, 1.42, 1.49),
              strike_tasks=(("r_fist", (-0.05, -0.20, 0.03), 0.05, (True, True, True)),),
              via_offset=(-0.20, 0.20, 0.0),
              via_tasks=(("r_fist", (0.15, -0.15, 0.02), 0.05, (True, True, True)),)),
    Technique("shield", "l", "l_forearm", "lead-arm shield: the forearm is raised to cover the head or the body",
              depth=0.30, lateral=(0.03, 0.11, 0.19), heights=(1.30, 1.44, 1.58),
              strike_tasks=(("l_fist", (0.0, 0.0, 0.17), 0.05, (True, True, True)),)),
)

# The guard (boxing stance, left lead): fists in front of the chin, elbows down and in.
GUARD_GOALS = {
    "l_fist": (0.30, 0.10, 1.53), "l_elbow": (0.12, 0.22, 1.24),
    "r_fist": (0.22, -0.09, 1.50), "r_elbow": (0.08, -0.22, 1.22),
}


# ------------------------------------------------------------------------------ IK helpers
def dof_index(robot, names) -> np.ndarray:
    return np.array([robot.dof_index(n) for n in names], dtype=np.intp)


def arm_clearance(robot) -> ClearanceResiduals:
    """Soft keep-out for every arm geom against whatever the model lets it collide with."""
    bodies = {robot.model.body(f"{s}_{p}").id for s in "lr" for p in ARM_PARTS}
    geoms = [g for g in range(robot.model.ngeom) if robot.model.geom_bodyid[g] in bodies]
    return ClearanceResiduals(robot, geoms, margin_m=CLEARANCE_M, weight=10.0)


def solve_guard(robot, clearance=None) -> np.ndarray:
    q = np.zeros(len(robot.dof_names))
    q[robot.dof_index("l_fingers_x")] = -FINGER_CURL
    q[robot.dof_index("r_fingers_x")] = FINGER_CURL
    # Elbows first bent so the solver starts on the natural branch (forearm forward, not back).
    for side, sign in (("l", 1.0), ("r", -1.0)):
        q[robot.dof_index(f"{side}_elbow_z")] = -sign * 1.5
        q[robot.dof_index(f"{side}_shoulder_z")] = -sign * 0.6
        q[robot.dof_index(f"{side}_shoulder_x")] = -sign * 1.0
    index = dof_index(robot, side_dofs("l") + side_dofs("r"))
    tasks = [Task(site, np.array(p), 1.0 if "fist" in site else 0.3) for site, p in GUARD_GOALS.items()]
    return solve("guard", robot, q, index, tasks, q_ref=q, regularization=1e-3, extra=clearance).q


def grid(tech: Technique) -> list[np.ndarray]:
    """The 3×3 target grid, left–right × low–high, in world coordinates."""
    ys = tech.lateral if tech.side == "l" else tuple(-y for y in tech.lateral)
    return [np.array([tech.depth, y, z]) for z in tech.heights for y in ys]


def _offset(tech: Technique, offset) -> np.ndarray:
    return np.array(offset, dtype=np.float64) if tech.side == "l" else mirror(offset)


def keyframe(robot, tech: Technique, guard: np.ndarray, index: np.ndarray, effector_goal: np.ndarray,
             extra_tasks, straight: bool, clearance=None, what: str = "keyframe") -> tuple[np.ndarray, float]:
    tasks = [Task(tech.effector, effector_goal, 1.0)]
    for site, off, weight, axes in extra_tasks:
        tasks.append(Task(site, effector_goal + _offset(tech, off), weight, tuple(axes)))
    ref = guard.copy()
    weights = np.ones(index.size)
    if straight:  # a jab ends with the elbow (nearly) straight
        k = list(index).index(robot.dof_index(f"{tech.side}_elbow_z"))
        ref[index[k]] = 0.0
        weights[k] = 30.0
    result = solve(what, robot, guard, index, tasks, q_ref=ref, ref_weights=weights, regularization=2e-5,
                   extra=clearance)
    return result.q, result.error_m


def path(q0: np.ndarray, q1: np.ndarray, q_via: np.ndarray | None, tau: np.ndarray) -> np.ndarray:
    """Joint-space path at normalized times tau: min-jerk timing along a line or a Bézier through q_via."""
    s = min_jerk(tau)[:, None]
    if q_via is None:
        return q0 + (q1 - q0) * s
    c = 2.0 * q_via - 0.5 * (q0 + q1)  # control point so that B(1/2) = q_via
    return (1 - s) ** 2 * q0 + 2 * s * (1 - s) * c + s**2 * q1


def repair_path(robot, clearance: ClearanceResiduals, tech: Technique, index: np.ndarray, full: np.ndarray,
                tau: np.ndarray, rounds: int = 6, what: str = "path") -> np.ndarray:
    """Push a path out of the body where it grazes it, smoothly, keeping both ends.

    At the sample of deepest penetration, IK (clearance term + the effector held where it is)
    finds a clear posture; the difference is added along the whole path with a bump
    b(s) ∝ s^A (1 − s)^C, s = min_jerk(τ), A, C ≥ 2, which is 0 with zero slope at both ends and
    peaks (at 1) at the repaired sample, so the path stays smooth and bell-timed.

    Each decision (is the path clear, which sample is deepest, is it inside the repair window)
    goes through shared.decisions, so rounding cannot flip it silently between machines.
    """
    s = min_jerk(tau)
    for round_ in range(rounds):
        gaps = np.array([min((c[2] for c in clearance.contacts(q)), default=clearance.margin) for q in full])
        at = f"{what}, repair round {round_ + 1}"
        if at_least(gaps.min(), 0.0, f"{at}: deepest clearance (m)"):
            break  # clear
        k = unique_argmin(gaps, f"{at}: clearance along the path (m)")
        lo_s, hi_s = REPAIR_WINDOW
        if not (at_least(s[k], lo_s, f"{at}: progress s of the deepest sample")
                and at_least(hi_s, s[k], f"{at}: progress s of the deepest sample")):
            break  # grazing near an end keyframe (a bump there would distort the whole path)
        q_w = full[k]
        hold = Task(tech.effector, robot.site_position(tech.effector, q_w), 0.1)
        fixed = solve(f"{at} at s={s[k]:.3f}", robot, q_w, index, [hold], q_ref=q_w, regularization=1e-4,
                      extra=clearance).q
        # s^A (1 − s)^C peaks at s = A / (A + C): put the peak (1) at s_k, A, C ≥ 2 for zero end slopes
        near = min(s[k], 1 - s[k])
        a, c = 2 * s[k] / near, 2 * (1 - s[k]) / near
        bump = _bump(s, float(s[k]), float(a), float(c))
        step = (fixed - q_w)[None, :] * bump[:, None]
        # scale the whole step (not clip samples: that would put kinks in the path) to stay in limits
        lo, hi = robot.limits[:, 0], robot.limits[:, 1]
        room = np.where(step > 0, (hi - full) / np.where(step > 0, step, 1), np.where(step < 0, (lo - full) / np.where(step < 0, step, -1), np.inf))
        alpha = float(np.clip(room.min(), 0.0, 1.0))
        if alpha <= 0.0:
            break
        full = full + alpha * step
    return full


def _bump(s: np.ndarray, peak: float, a: float, c: float) -> np.ndarray:
    """(s / peak)^a ((1 − s) / (1 − peak))^c, by math.pow per sample: numpy's power ufunc has an
    AVX-512 (SVML) variant that rounds differently, and the bump feeds the next repair's IK."""
    return np.array([math.pow(x / peak, a) * math.pow((1.0 - x) / (1.0 - peak), c) for x in s.tolist()])


def min_clearance(clearance: ClearanceResiduals, full: np.ndarray) -> float:
    """Smallest arm distance to the body/other arm along a path (negative = penetration), up to the margin."""
    gaps = [min((c[2] for c in clearance.contacts(q)), default=clearance.margin) for q in full[::4]]
    return float(min(gaps))


def effector_path_length(robot, site: str, full: np.ndarray) -> float:
    pts = np.array([robot.site_position(site, q) for q in full[::5]])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


# ------------------------------------------------------------------------------ authoring
def technique_dofs(tech: Technique) -> list[str]:
    return side_dofs(tech.side) + list(SPINE_TWIST)


def exemplar_path(robot, tech: Technique, guard: np.ndarray, target: np.ndarray,
                  clearance=None) -> tuple[np.ndarray, float]:
    """The sampled path (SAMPLES, 132) of one exemplar, at tau = linspace(0, 1, SAMPLES), and the
    strike keyframe's effector error (m)."""
    index = dof_index(robot, technique_dofs(tech))
    tau = np.linspace(0.0, 1.0, SAMPLES)
    where = f"{tech.name} target {np.round(target, 3).tolist()}"
    q_end, err_end = keyframe(robot, tech, guard, index, target, tech.strike_tasks, tech.straight_arm, clearance,
                              what=f"{where}: strike keyframe")
    q_via = None
    if tech.via_offset is not None:
        q_via, _ = keyframe(robot, tech, guard, index, target + _offset(tech, tech.via_offset),
                            tech.via_tasks, False, clearance, what=f"{where}: via keyframe")
    full = path(guard, q_end, q_via, tau)
    if clearance is not None:
        full = repair_path(robot, clearance, tech, index, full, tau, what=where)
    return full, err_end


def author_primitive(robot, tech: Technique, guard: np.ndarray, log=print, clearance=None) -> Primitive:
    names = technique_dofs(tech)
    index = dof_index(robot, names)
    tau = np.linspace(0.0, 1.0, SAMPLES)
    exemplars = []
    for target in grid(tech):
        where = f"{tech.name} target {np.round(target, 3).tolist()}"
        full, err_end = exemplar_path(robot, tech, guard, target, clearance)
        # Duration from the distance the effector travels: 0.3 s for a short jab, up to 0.8 s.
        length = effector_path_length(robot, tech.effector, full)
        duration = stable_round(float(np.clip(0.22 + 0.55 * length, 0.3, 0.8)), 3, f"{where}: duration (s)")
        angles = full[:, index]
        coeffs = rbf.fit_coefficients(tau, angles, K)
        fit = rbf.evaluate(coeffs, tau) - angles
        q_fit_end = guard.copy()
        q_fit_end[index] = rbf.evaluate(coeffs, np.array([1.0]))[0]
        reach = float(np.linalg.norm(robot.site_position(tech.effector, q_fit_end) - target))
        gap = min_clearance(clearance, full) if clearance is not None else float("nan")
        log(f"{tech.name:8s} target {np.round(target, 3).tolist()}: duration {duration:.3f} s, "
            f"RBF fit MSE {np.mean(fit ** 2):.2e} rad², max {np.abs(fit).max():.2e} rad; "
            f"IK error {100 * err_end:.2f} cm, fitted end error {100 * reach:.2f} cm, "
            f"min clearance {100 * gap:.1f} cm")
        exemplars.append(Exemplar(adverbs=[round(float(v), 6) for v in target], duration_s=duration,
                                  coefficients=np.round(coeffs, 9).tolist(),
                                  source=f"models/primitives/author.py: IK keyframes, min-jerk path, {SAMPLES} samples"))
    pts = np.array([e.adverbs for e in exemplars])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    lo[0] -= DEPTH_MARGIN_M  # the depth is one value on the grid; requests may vary it a little
    hi[0] += DEPTH_MARGIN_M
    adverbs = [Adverb(name=f"target_{a}", min=round(float(l), 6), max=round(float(h), 6), unit="m")
               for a, l, h in zip("xyz", lo, hi)]
    pre = Precondition(posture="guard", joints={n: round(float(guard[robot.dof_index(n)]), 9) for n in names},
                       tolerance_rad=GUARD_TOLERANCE_RAD)
    return Primitive(name=tech.name, description=tech.description, dofs=names, rbf_count=K,
                     effector=tech.effector, adverbs=adverbs, exemplars=exemplars, precondition=pre)


def guard_posture(robot, guard: np.ndarray) -> Posture:
    listed = side_dofs("l") + side_dofs("r") + [f"{s}_{j}_{a}" for s in "lr" for j in ("fingers",) for a in "xyz"]
    listed += [f"{s}_elbow_x" for s in "lr"] + [f"{s}_wrist_y" for s in "lr"] + [f"{s}_clavicle_y" for s in "lr"]
    listed += list(SPINE_TWIST)
    joints = {n: round(float(guard[robot.dof_index(n)]), 9) for n in ares.DOF_NAMES if n in set(listed)}
    return Posture(name="guard", description="boxing guard, left lead: fists before the chin, elbows down and in; "
                   "the start posture of every primitive", tolerance_rad=GUARD_TOLERANCE_RAD, joints=joints,
                   source="models/primitives/author.py: IK for the fist and elbow goals GUARD_GOALS")


def build(log=print, only: tuple[str, ...] | None = None) -> dict[str, str]:
    """File name → text of every generated file (the guard and, with ``only``, just those primitives)."""
    from shared.robot import Robot

    robot = Robot.load()
    clearance = arm_clearance(robot)
    guard = solve_guard(robot, clearance)
    log(f"guard    min clearance {100 * min_clearance(clearance, guard[None, :]):.1f} cm")
    for site, goal in GUARD_GOALS.items():
        log(f"guard    {site:8s} error {100 * np.linalg.norm(robot.site_position(site, guard) - goal):.2f} cm")
    files = {"guard.json": guard_posture(robot, guard).to_json()}
    for tech in TECHNIQUES:
        if only is not None and tech.name not in only:
            continue
        files[f"{tech.name}.json"] = author_primitive(robot, tech, guard, log, clearance).to_json()
    return files


def differences(name: str, new_text: str, committed: Path) -> list[str]:
    """Why a committed file is not what this script makes (empty: it is), in what matters:
    dense trajectories within 1e-6 rad, everything else exactly (Primitive.differences)."""
    if not committed.exists():
        return [f"{committed} does not exist"]
    if name == "guard.json":
        return Posture.model_validate_json(new_text).differences(Posture.load(committed))
    return Primitive.from_json(new_text, origin=name).differences(Primitive.load(committed))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if a committed file is not what this script makes (trajectories within 1e-6 rad, "
                             "durations, adverbs and metadata exactly)")
    parser.add_argument("--only", nargs="+", choices=[t.name for t in TECHNIQUES], default=None,
                        help="only these primitives (and the guard)")
    parser.add_argument("--output", type=Path, default=HERE)
    args = parser.parse_args(argv)
    try:
        files = build(only=None if args.only is None else tuple(args.only))
    except (AuthoringError, UnstableDecisionError) as exc:
        print(f"author.py: {exc}", file=sys.stderr)
        return 2
    if args.check:
        stale = {name: differences(name, text, args.output / name) for name, text in files.items()}
        stale = {name: found for name, found in stale.items() if found}
        for name, found in stale.items():
            print(f"{args.output / name} differs from what models/primitives/author.py makes:", file=sys.stderr)
            for line in found[:10]:
                print(f"  {line}", file=sys.stderr)
            if len(found) > 10:
                print(f"  ... and {len(found) - 10} more", file=sys.stderr)
        if stale:
            print(f"stale: {', '.join(stale)}: run models/primitives/author.py", file=sys.stderr)
            return 1
        print("primitive files are up to date")
        return 0
    for name, text in files.items():
        (args.output / name).write_text(text)
        print(f"wrote {args.output / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
