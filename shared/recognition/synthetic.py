"""Small synthetic primitives (9-exemplar, 3×3 target grid, smooth strike-like curves) for the
recognition tests and benchmarks, until and besides the authored files in models/primitives/.

Usage::

    prim = synthetic_primitive("strike", dofs=12, seed=3)
    frames = performance(prim, adverbs=[0.42, 0.0, 1.4], frames=80)  # (80, 12)
    q, t, labels = body_stream(prims, [Step("hold", 0.5), Step("move", 0.4, 0, (0.56, 0.16, 1.47)),
                                       Step("goto", 0.6), Step("hold", 0.5)])   # whole-body frames
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared import rbf
from shared.primitive import Adverb, Exemplar, Primitive

GRID_Y = (-0.2, 0.0, 0.2)
GRID_Z = (1.2, 1.4, 1.6)


def synthetic_primitive(name: str, dofs: int = 12, *, seed: int = 0, exemplars_grid: int = 3,
                        samples: int = 120, rbf_count: int = 25, start: np.ndarray | None = None) -> Primitive:
    """A primitive whose DOFs move from a shared start posture to adverb-dependent end angles.

    Every exemplar is a min-jerk reach plus a seeded wobble; the end angle is a smooth (non-linear)
    function of the target, so interpolation is not trivially linear.
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, samples)
    s = (10 * t**3 - 15 * t**4 + 6 * t**5)[:, None]
    start = rng.uniform(-0.6, 0.6, dofs) if start is None else np.asarray(start, dtype=np.float64)
    base = rng.uniform(-1.2, 1.2, dofs)
    gain_y, gain_z = rng.uniform(-1.5, 1.5, (2, dofs))
    curve = rng.uniform(-0.8, 0.8, dofs)
    wobble = rng.uniform(-0.3, 0.3, dofs)
    freq = rng.integers(1, 3, dofs)
    ys = np.linspace(GRID_Y[0], GRID_Y[-1], exemplars_grid)
    zs = np.linspace(GRID_Z[0], GRID_Z[-1], exemplars_grid)
    exemplars = []
    for y in ys:
        for z in zs:
            x = 0.4 + 0.05 * (z - 1.2)  # reach varies a little with height
            end = base + gain_y * y + gain_z * (z - 1.4) + curve * (y * y - 0.02)
            angles = start + (end - start) * s + wobble * np.sin(np.pi * freq * t[:, None]) * (1 + y)
            coeffs = rbf.fit_coefficients(t, angles, rbf_count)
            exemplars.append(Exemplar(adverbs=[x, float(y), float(z)], duration_s=0.6 + 0.2 * (z - 1.2),
                                      coefficients=coeffs.tolist(), source=f"synthetic seed {seed}"))
    xs = [e.adverbs[0] for e in exemplars]
    return Primitive(
        name=name,
        description=f"synthetic {dofs}-DOF primitive (seed {seed}) for recognition tests",
        dofs=[f"{name}_dof{d}" for d in range(dofs)],
        rbf_count=rbf_count,
        adverbs=[Adverb(name="target_x", min=min(xs), max=max(xs)),
                 Adverb(name="target_y", min=float(ys[0]), max=float(ys[-1])),
                 Adverb(name="target_z", min=float(zs[0]), max=float(zs[-1]))],
        exemplars=exemplars,
    )


def random_adverbs(primitive: Primitive, rng: np.random.Generator) -> np.ndarray:
    """A mixing point drawn uniformly in the exemplars' adverb box."""
    pts = primitive.exemplar_adverbs
    return rng.uniform(pts.min(axis=0), pts.max(axis=0))


def performance(primitive: Primitive, adverbs: np.ndarray, frames: int) -> np.ndarray:
    """Joint angles (frames, j) of the variation at ``adverbs``, sampled at ``frames`` times over [0, 1]."""
    return primitive.trajectory(np.asarray(adverbs, dtype=np.float64), np.linspace(0.0, 1.0, frames))


def realistic_stream(primitive: Primitive, frames: int, *, seed: int = 0, rate_hz: float = 100.0,
                     others: list[Primitive] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A long stream (frames, j): performances of the primitive at random adverbs and durations,
    joined by 0.2–0.5 s min-jerk transitions, interleaved with other primitives' movements (over
    the same DOF count) if given. Returns (frames, is_instance bool per frame)."""
    rng = np.random.default_rng(seed)
    j = len(primitive.dofs)
    chunks, truth = [], []
    last = None
    total = 0
    while total < frames:
        source = primitive
        if others and rng.random() < 0.5:
            source = others[int(rng.integers(len(others)))]
        p = random_adverbs(source, rng)
        _, duration = source.variation(p)
        duration *= rng.uniform(0.8, 1.25)
        move = performance(source, p, max(int(duration * rate_hz), 10))[:, :j]
        if last is not None:
            steps = int(rng.uniform(0.2, 0.5) * rate_hz)
            u = np.linspace(0.0, 1.0, steps + 2)[1:-1, None]
            u = 10 * u**3 - 15 * u**4 + 6 * u**5
            chunks.append(last + (move[0] - last) * u)
            truth.append(np.zeros(steps, dtype=bool))
        chunks.append(move)
        truth.append(np.full(len(move), source is primitive))
        last = move[-1]
        total += len(move) + (len(chunks[-2]) if len(chunks) > 1 else 0)
    return np.vstack(chunks)[:frames], np.concatenate(truth)[:frames]


@dataclass(frozen=True)
class Step:
    """One piece of a whole-body stream: a primitive's movement, a hold, a move to a posture."""

    kind: str  # "move" (primitive at adverbs over duration), "hold", "goto" (min-jerk to a posture), "reverse"
    seconds: float
    primitive: int = -1  # index into the primitives (move, reverse)
    adverbs: tuple[float, ...] = ()
    phase: float = 1.0  # move: stop at this phase (a held mid-movement posture follows with "hold")
    target: tuple[float, ...] | None = None  # goto: full Ares joint vector (None: the guard)


def body_stream(primitives: Sequence[Primitive], steps: Sequence[Step], *, rate_hz: float = 100.0,
                guard: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whole-body frames (T, 132) in Ares DOF order, times (T,) and labels (T,) (primitive index, −1
    none) of a scripted stream, kinematic: the body is the guard posture but for the moving
    primitive's DOFs, whose plan is clipped into the joint limits as the robot's commands are.
    A move's frames are labelled from its first frame (the guard) to the first frame at or past
    its end, as the controller's events label them."""
    from shared import ares
    from shared.control.posture import Posture
    from shared.robot import Robot

    limits = Robot.load().limits
    q = (Posture.load().vector(ares.DOF_NAMES) if guard is None else np.asarray(guard, dtype=np.float64)).copy()
    guard_q = q.copy()
    index = {d: i for i, d in enumerate(ares.DOF_NAMES)}
    dt = 1.0 / rate_hz
    frames, labels = [q.copy()], [-1]
    for step in steps:
        n = max(int(round(step.seconds * rate_hz)), 1)
        if step.kind == "hold":
            frames += [q.copy() for _ in range(n)]
            labels += [-1] * n
        elif step.kind == "goto":
            start = q.copy()
            end = guard_q if step.target is None else np.asarray(step.target, dtype=np.float64)
            for i in range(1, n + 1):
                u = i / n
                q = start + (end - start) * (10 * u**3 - 15 * u**4 + 6 * u**5)
                frames.append(q.copy())
                labels.append(-1)
        elif step.kind in ("move", "reverse"):
            p = primitives[step.primitive]
            cols = np.array([index[d] for d in p.dofs])
            last = int(np.ceil(step.seconds * step.phase * rate_hz - 1e-9))
            phases = np.minimum(np.arange(1, last + 1) * dt / step.seconds, step.phase)
            if step.kind == "reverse":
                phases = step.phase - phases
            plan = np.clip(p.trajectory(np.asarray(step.adverbs, dtype=np.float64), phases),
                           limits[cols, 0], limits[cols, 1])
            label = step.primitive if step.kind == "move" else -1
            if step.kind == "move":
                labels[-1] = label  # the movement's first frame is the guard it starts from
            for row in plan:
                q = q.copy()
                q[cols] = row
                frames.append(q)
                labels.append(label)
        else:
            raise ValueError(f"unknown step kind {step.kind!r}")
    times = np.arange(len(frames)) * dt
    return np.array(frames), times, np.array(labels)
