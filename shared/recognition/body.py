"""Which body DOFs a whole-body recognizer looks at, and where each primitive holds them.

A primitive moves its own DOFs (``Primitive.dofs``); while it plays, the robot holds the rest of
the body in the precondition posture (the defensive posture module drives every DOF the primitive
does not command to the guard). So a primitive's *context* is the DOFs of :data:`CONTEXT_JOINTS`
(both arms but the fingers, the neck and head, and six spine joints spread along the spine) that
it does not move, expected at the precondition posture's values. The precondition names a posture
(``Primitive.precondition.posture``); when a posture file of that name exists beside the
primitive files (``guard.json``), it gives every context DOF (unlisted DOFs are 0, as the
controller commands them). A primitive fitted from human motion names a posture that exists only
in its own file (``mocap_guard``): it is performed by people, who differ from each other and from
the robot, so it is seen through arm features that transfer across people (``features.py``: fist
position and elbow bend), gets no context, and its rest posture is its exemplars' mean start, as
features, known to within their spread.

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
from shared.recognition.features import DEFAULT_FEATURES, ArmFeatures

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
    values: np.ndarray  # rad (or feature units)
    held: bool  # the rest must be held still before a movement (the robot); people do not stop


@dataclass(frozen=True)
class FeatureView:
    """A primitive performed by people, seen through arm features (``features.py``)."""

    arm: ArmFeatures
    inputs: np.ndarray  # indices into BodyModel.inputs of the arm's 12 DOFs (arm.dofs order)
    columns: np.ndarray  # indices into BodyModel.dof_names of the 4 feature columns
    order: np.ndarray  # where each of arm.dofs is among the primitive's DOFs


@dataclass(frozen=True)
class BodyModel:
    """Columns of the filter (``dof_names``: joint DOFs, then features) and where they come from
    (``inputs``: the Ares DOFs a frame must have; the joint columns are the first of them)."""

    dof_names: tuple[str, ...]
    inputs: tuple[str, ...]
    joints: int  # the first ``joints`` columns are joint DOFs (inputs[:joints])
    own: tuple[np.ndarray, ...]  # per primitive: indices of its columns (Primitive.dofs order, or features)
    context: tuple[np.ndarray, ...]  # per primitive: indices of the DOFs it holds still
    context_values: tuple[np.ndarray, ...]
    group: tuple[int, ...]  # per primitive: index into groups
    groups: tuple[RestGroup, ...]
    views: tuple[FeatureView | None, ...]  # per primitive: its feature view (people) or None (the robot)
    hold_var: np.ndarray  # (B,) variance of a column held at rest (joints: set by the options; features: data)
    noise_gain: np.ndarray  # (B,) how joint noise reaches a column
    log_other: np.ndarray  # (B,) log density of a column under 'other motion'

    @classmethod
    def build(cls, primitives: Sequence[Primitive], posture_dir: Path = PRIMITIVES_DIR,
              whole_body: bool = True, hold_var: float = 0.0, features: str = DEFAULT_FEATURES) -> BodyModel:
        """Joint columns = the robot primitives' own DOFs, then (``whole_body``) the context DOFs;
        feature columns (of kind ``features``, ``features.py``) for the primitives fitted from motion
        capture (no posture file)."""
        from shared.robot import Robot

        limits_all = Robot.load().limits
        full = {d: i for i, d in enumerate(ares.DOF_NAMES)}
        postures: dict[str, np.ndarray | None] = {}
        for p in primitives:
            name = p.precondition.posture
            if name not in postures:
                path = Path(posture_dir) / f"{name}.json"
                postures[name] = Posture.load(path).vector(ares.DOF_NAMES) if path.is_file() else None
        views_of: list[ArmFeatures | None] = []
        for p in primitives:
            arm = None
            if postures[p.precondition.posture] is None and p.effector in ("l_fist", "r_fist"):
                candidate = ArmFeatures.load(p.effector[0], features)
                if set(candidate.dofs) <= set(p.dofs):
                    arm = candidate
            views_of.append(arm)
        names: dict[str, None] = {}
        for p, arm in zip(primitives, views_of):
            if arm is None:
                for d in p.dofs:
                    names.setdefault(d)
        if whole_body and any(v is not None for v in postures.values()):
            for d in CONTEXT_DOFS:
                names.setdefault(d)
        joint_names = list(names)
        inputs: dict[str, None] = dict.fromkeys(joint_names)
        for arm in views_of:
            if arm is not None:
                for d in arm.dofs:
                    inputs.setdefault(d)
        feature_names: list[str] = []
        for i, (p, arm) in enumerate(zip(primitives, views_of)):
            if arm is not None:
                feature_names += [f"{p.name}:{n}" for n in arm.names]
        dof_names = tuple(joint_names + feature_names)
        index = {d: i for i, d in enumerate(dof_names)}
        input_index = {d: i for i, d in enumerate(inputs)}
        b = len(dof_names)
        hv = np.full(b, float(hold_var))
        gain = np.ones(b)
        span = np.maximum(limits_all[[full[d] for d in joint_names], 1] - limits_all[[full[d] for d in joint_names], 0],
                          np.radians(1.0))
        log_other = np.concatenate([-np.log(span), np.zeros(len(feature_names))])
        own, context, context_values, group, views = [], [], [], [], []
        group_keys: list[str] = []
        group_info: list[tuple] = []
        for p, arm in zip(primitives, views_of):
            vec = postures[p.precondition.posture]
            if arm is None:
                own.append(np.array([index[d] for d in p.dofs], dtype=np.intp))
                views.append(None)
            else:
                cols = np.array([index[f"{p.name}:{n}"] for n in arm.names], dtype=np.intp)
                own.append(cols)
                order = np.array([p.dofs.index(d) for d in arm.dofs], dtype=np.intp)
                views.append(FeatureView(arm, np.array([input_index[d] for d in arm.dofs], dtype=np.intp), cols, order))
                gain[cols] = arm.spec.noise_gain
                log_other[cols] = [-np.log(hi - lo) for lo, hi in arm.spec.range]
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
                group_info.append((p, arm, vec))
            group.append(group_keys.index(key))
        groups = []
        for key, (p, arm, vec) in zip(group_keys, group_info):
            members = [q for q, g in zip(primitives, group) if group_keys[g] == key]
            if vec is not None:
                dofs = joint_names  # the posture file defines every joint column
                groups.append(RestGroup(key, np.array([index[d] for d in dofs], dtype=np.intp),
                                        np.array([vec[full[d]] for d in dofs]), held=True))
            elif arm is not None:
                # people start a movement from wherever their guard is: the start posture is the
                # exemplars' mean start, as features, known to within their spread
                lim = limits_all[[full[d] for d in p.dofs]]
                starts = np.array([np.clip(p.exemplar_trajectory(e, np.zeros(1))[0], lim[:, 0], lim[:, 1])
                                   for e in range(len(p.exemplars))])
                feats = arm(starts[:, views[primitives.index(p)].order])
                cols = own[primitives.index(p)]
                hv[cols] = feats.var(axis=0) + np.square(arm.spec.floor)
                groups.append(RestGroup(key, cols, feats.mean(axis=0), held=False))
            else:
                joints: dict[str, float] = {}
                for m in members:
                    joints.update(m.precondition.joints)
                dofs = [d for d in joint_names if d in joints]
                groups.append(RestGroup(key, np.array([index[d] for d in dofs], dtype=np.intp),
                                        np.array([joints[d] for d in dofs]), held=False))
        return cls(dof_names=dof_names, inputs=tuple(inputs), joints=len(joint_names), own=tuple(own),
                   context=tuple(context), context_values=tuple(context_values), group=tuple(group),
                   groups=tuple(groups), views=tuple(views), hold_var=hv, noise_gain=gain, log_other=log_other)

    def limits(self) -> np.ndarray:
        """(J, 2) joint limits of the joint columns from the Ares model."""
        from shared.robot import Robot

        lim = Robot.load().limits
        full = {d: i for i, d in enumerate(ares.DOF_NAMES)}
        return lim[[full[d] for d in self.dof_names[: self.joints]]]

    def frame_columns(self, frames: np.ndarray) -> np.ndarray:
        """The filter's columns (T, B) from frames (T, len(inputs)) of the input DOFs."""
        if not any(v is not None for v in self.views):
            return frames  # the joint columns are the inputs
        out = np.empty((frames.shape[0], len(self.dof_names)))
        out[:, : self.joints] = frames[:, : self.joints]
        for v in self.views:
            if v is not None:
                out[:, v.columns] = v.arm(frames[:, v.inputs])
        return out
