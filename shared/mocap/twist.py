"""Rest twists: bone directions fix a rig's rest pose only up to a twist about each bone; the
motion decides it. :func:`tune_twists` searches, per aligned source joint, the twist that keeps
Ares's joints inside their limits best over sampled frames (see ``shared.mocap.retarget``).

Usage (via the retargeter)::

    twists = Retargeter().calibrate(motions, smap)   # {source joint: degrees}
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from shared import ares
from shared.mocap.skeletons import SkeletonMap

if TYPE_CHECKING:
    from shared.mocap.retarget import Retargeter

TWIST_FRAMES = 60  # frames the per-clip twist search looks at
TWIST_STEP_DEG = 15.0
RUN_STEP_DEG = 45.0
# cost (rad of limit excess per frame) of one radian of twist: a twist must earn its keep, so an
# ill-determined one (no motion that needs it) stays near zero
TWIST_PENALTY = 0.02


def tune_twists(rt: Retargeter, smap: SkeletonMap, sk, gs: list[Rotation], base: list[Rotation],
                corrections: list[Rotation], axes: dict[str, np.ndarray], Cr: Rotation) -> dict[str, float]:
    """Per aligned source joint, the twist (rad) about its rest bone that keeps Ares's joints
    inside their limits best over the clip. Bone directions fix a rest pose only up to a twist
    about each bone, and a wrong twist turns e.g. elbow flexion into a locked elbow axis.

    Coordinate search over a grid: first "subtree" moves (a joint and its collinear descendants
    twist together, which turns a hinge's axis in its parent's frame), then single-joint moves."""
    rest = [c * b for c, b in zip(corrections, base)]
    targets = rt._world_targets(smap, sk, gs, rest, Cr)
    m = len(gs[0])
    identity = Rotation.from_quat(np.tile([0, 0, 0, 1.0], (m, 1)))
    entries = {e.source: e for e in smap.joints}
    entry_of_last = {e.ares[-1]: e for e in smap.joints}
    entry_of_member = {a: e for e in smap.joints for a in e.ares}
    first_of = {e.ares[0]: e for e in smap.joints}
    kids_of = {e.source: [first_of[c] for c in ares.JOINTS if rt.parent[c] == e.ares[-1] and c in first_of]
               for e in smap.joints}

    def world_of(j: str | None, tg: dict[str, Rotation]) -> Rotation:
        while j is not None and j not in entry_of_member:
            j = rt.parent[j]
        if j is None:
            return identity
        e = entry_of_member[j]
        if j in entry_of_last:
            return tg[e.source]
        pw = world_of(rt.parent[e.ares[0]], tg)
        k = e.ares.index(j) + 1
        return pw * Rotation.from_rotvec((pw.inv() * tg[e.source]).as_rotvec() * k / len(e.ares))

    def chain_cost(e, tg: dict[str, Rotation]) -> float:
        pw = world_of(rt.parent[e.ares[0]], tg)
        step = Rotation.from_rotvec((pw.inv() * tg[e.source]).as_rotvec() / len(e.ares))
        return rt._excess(e.ares[0], step) * len(e.ares)  # chain members share one rotation

    def descendants(name: str) -> list[str]:
        i = sk.index(name)
        out, stack = [], sk.children(i)
        while stack:
            c = stack.pop()
            out.append(sk.names[c])
            stack.extend(sk.children(c))
        return out

    # entries without a bone of their own (e.g. a hand whose end site has zero length) inherit
    # the rest correction of their nearest aligned ancestor, so they twist along with it
    followers: dict[str, list[str]] = {x: [] for x in axes}
    for e in smap.joints:
        if e.source in axes:
            continue
        i = sk.parents[sk.index(e.source)]
        while i >= 0 and sk.names[i] not in axes:
            i = sk.parents[i]
        if i >= 0:
            followers[sk.names[i]].append(e.source)

    def turn(tg: dict[str, Rotation], x: str, theta: float) -> None:
        r = Rotation.from_rotvec(-theta * axes[x])
        for y in [x, *followers[x]]:
            tg[y] = targets[y] * r

    twists = {name: 0.0 for name in axes}

    def search(group: list[str]) -> None:
        affected = {y: entries[y] for x in group for y in [x, *followers[x]]}
        for y in list(affected):
            affected.update({k.source: k for k in kids_of[y]})

        def cost(theta: float) -> float:
            tg = dict(targets)
            for x in group:
                turn(tg, x, theta)
            return sum(chain_cost(e, tg) for e in affected.values()) + TWIST_PENALTY * m * abs(theta)

        coarse = np.radians(np.arange(-180, 180, TWIST_STEP_DEG))
        best = float(coarse[int(np.argmin([cost(t) for t in coarse]))])
        fine = best + np.radians(np.arange(-TWIST_STEP_DEG, TWIST_STEP_DEG + 1e-9, TWIST_STEP_DEG / 3))
        best = float(fine[int(np.argmin([cost(t) for t in fine]))])
        tg = dict(targets)
        for x in group:
            turn(tg, x, best)
            twists[x] = (twists[x] + best + np.pi) % (2 * np.pi) - np.pi
        targets.update(tg)

    def run_search(run: list[str]) -> None:
        """Joint grid search over a collinear run (clavicle, upper arm, forearm): twist k turns
        joints k.. of the run together, so a hinge can be brought onto its axis while the
        joint above absorbs the turn."""
        affected = {y: entries[y] for x in run for y in [x, *followers[x]]}
        for y in list(affected):
            affected.update({k.source: k for k in kids_of[y]})
        grid = np.radians(np.arange(-180, 180, RUN_STEP_DEG))
        best, best_cost = None, np.inf
        for combo in itertools.product(grid, repeat=len(run)):
            total = np.cumsum(combo)
            tg = dict(targets)
            for x, t in zip(run, total):
                turn(tg, x, t)
            c = sum(chain_cost(e, tg) for e in affected.values()) + TWIST_PENALTY * m * float(np.abs(combo).sum())
            if c < best_cost:
                best, best_cost = np.cumsum(combo), c
        tg = dict(targets)
        for x, t in zip(run, best):
            turn(tg, x, t)
            twists[x] = (twists[x] + t + np.pi) % (2 * np.pi) - np.pi
        targets.update(tg)

    order = [e.source for e in smap.joints if e.source in axes]
    in_run: set[str] = set()
    for name in order:
        if name in in_run:
            continue
        run = [name]
        while len(run) < 3:
            nxt = [sk.names[c] for c in sk.children(sk.index(run[-1]))
                   if sk.names[c] in axes and sk.names[c] in entries
                   and float(axes[sk.names[c]] @ axes[run[-1]]) > np.cos(np.radians(25))]
            if len(nxt) != 1:
                break
            run.append(nxt[0])
        if len(run) > 1:
            run_search(run)
            in_run.update(run)
        else:
            search(run)
    for mode in ("subtree", "single"):
        for name in order:
            group = [name]
            if mode == "subtree":
                group += [d for d in descendants(name) if d in axes and d in entries
                          and float(axes[d] @ axes[name]) > np.cos(np.radians(25))]
            search(group)
    return twists
