"""Which body DOFs a whole-body recognizer looks at, and where each primitive holds them.

A primitive moves its own DOFs (``Primitive.dofs``); while it plays, the robot holds the rest of
the body in the precondition posture (the defensive posture module drives every DOF the primitive
does not command to the guard). So a primitive's *context* is the DOFs of :data:`CONTEXT_JOINTS`
(both arms but the fingers, the neck and head, and six spine joints spread along the spine) that
it does not move, expected at the precondition posture's values. The precondition names a posture
(``Primitive.precondition.posture``); when a posture file of that name exists beside the
primitive files (``guard.json``), it gives every context DOF (unlisted DOFs are 0, as the
controller commands them). A primitive fitted from human motion names a posture that exists only
in its own file (``mocap_guard``): it gets no context, and its rest posture is the joints its
precondition lists.

The *rest posture* of a group of primitives sharing a precondition is the posture over all DOFs it
defines among the body DOFs: the state a movement of the group must start from (§IV-B).

Usage::

    body = BodyModel.build(primitives)             # loads the posture files it needs
    body.dof_names                                 # every column a frame must have
    body.own[i], body.context[i], body.context_values[i], body.group[i]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared import ares
from shared.control.posture import Posture
from shared.primitive import PRIMITIVES_DIR, Primitive

#: Joints a strike holds still when it does not move them (3 DOF each; fingers left out: they are
#: one passive unit on Ares and get knocked about by contact).
CONTEXT_JOINTS: tuple[str, ...] = (
    "l_clavicle", "l_shoulder", "l_elbow", "l_wrist",
    "r_clavicle", "r_shoulder", "r_elbow", "r_wrist",
    "neck", "head",
    "spine_04", "spine_08", "spine_12", "spine_16", "spine_20", "spine_24",
)
CONTEXT_DOFS: tuple[str, ...] = tuple(f"{j}_{a}" for j in CONTEXT_JOINTS for a in ares.AXES)


@dataclass(frozen=True)
class RestGroup:
    """Primitives sharing one precondition posture: their common rest state."""

    posture: str
    dofs: np.ndarray  # indices into BodyModel.dof_names
    values: np.ndarray  # rad


@dataclass(frozen=True)
class BodyModel:
    dof_names: tuple[str, ...]
    own: tuple[np.ndarray, ...]  # per primitive: indices of its DOFs (in Primitive.dofs order)
    context: tuple[np.ndarray, ...]  # per primitive: indices of the DOFs it holds still
    context_values: tuple[np.ndarray, ...]
    group: tuple[int, ...]  # per primitive: index into groups
    groups: tuple[RestGroup, ...]

    @classmethod
    def build(cls, primitives: Sequence[Primitive], posture_dir: Path = PRIMITIVES_DIR,
              whole_body: bool = True) -> BodyModel:
        """Body DOFs = every primitive's own DOFs, then (``whole_body``) the context DOFs."""
        postures: dict[str, np.ndarray | None] = {}
        for p in primitives:
            name = p.precondition.posture
            if name not in postures:
                path = Path(posture_dir) / f"{name}.json"
                postures[name] = Posture.load(path).vector(ares.DOF_NAMES) if path.is_file() else None
        names: dict[str, None] = {}
        for p in primitives:
            for d in p.dofs:
                names.setdefault(d)
        if whole_body and any(v is not None for v in postures.values()):
            for d in CONTEXT_DOFS:
                names.setdefault(d)
        dof_names = tuple(names)
        index = {d: i for i, d in enumerate(dof_names)}
        full = {d: i for i, d in enumerate(ares.DOF_NAMES)}
        own, context, context_values, group = [], [], [], []
        group_keys: list[str] = []
        group_members: list[list[Primitive]] = []
        for p in primitives:
            own.append(np.array([index[d] for d in p.dofs], dtype=np.intp))
            vec = postures[p.precondition.posture]
            if vec is not None and whole_body:
                ctx = [d for d in CONTEXT_DOFS if d not in set(p.dofs)]
                context.append(np.array([index[d] for d in ctx], dtype=np.intp))
                context_values.append(np.array([vec[full[d]] for d in ctx]))
            else:
                context.append(np.zeros(0, dtype=np.intp))
                context_values.append(np.zeros(0))
            key = p.precondition.posture if vec is not None else f"{p.precondition.posture}@{p.name}"
            if key not in group_keys:
                group_keys.append(key)
                group_members.append([])
            group.append(group_keys.index(key))
            group_members[group[-1]].append(p)
        groups = []
        for key, members in zip(group_keys, group_members):
            vec = postures[members[0].precondition.posture]
            if vec is not None:
                dofs = list(dof_names)  # the posture file defines every body DOF
                values = [vec[full[d]] for d in dofs]
            else:
                joints: dict[str, float] = {}
                for m in members:
                    joints.update(m.precondition.joints)
                dofs = [d for d in dof_names if d in joints]
                values = [joints[d] for d in dofs]
            groups.append(RestGroup(posture=key, dofs=np.array([index[d] for d in dofs], dtype=np.intp),
                                    values=np.array(values, dtype=np.float64)))
        return cls(dof_names=dof_names, own=tuple(own), context=tuple(context),
                   context_values=tuple(context_values), group=tuple(group), groups=tuple(groups))

    def limits(self) -> np.ndarray:
        """(B, 2) joint limits of the body DOFs from the Ares model."""
        from shared.robot import Robot

        lim = Robot.load().limits
        full = {d: i for i, d in enumerate(ares.DOF_NAMES)}
        return lim[[full[d] for d in self.dof_names]]
