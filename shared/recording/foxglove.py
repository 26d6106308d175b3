"""The robot (and each mocap figure) for Foxglove's 3D panel: ``foxglove.FrameTransforms`` and a
``foxglove.SceneUpdate``, protobuf messages from Foxglove's own schema package, derived by the
recorder from joint states.

Frames: ``{src}/{stream}`` is a figure's root, a child of ``world`` (the robot at the origin, mocap
figures beside it, as in Rerun); each MuJoCo body is a frame ``{src}/{stream}/{body}``, a child of
its parent body's frame, so the panel's transform tree is the robot's kinematic tree. The scene
has one entity per body, locked to that body's frame, holding its geoms (boxes as cubes,
ellipsoids as spheres, capsules as a cylinder and two spheres); it is written once per figure
(``latched``: the MCAP sink repeats it at the start of every file it rotates to), after which a
pose is only transforms. Message timestamps are the MCAP log time, the clock Foxglove plays by.

Topics: ``foxglove/{src}/{stream}/transforms`` and ``foxglove/{src}/{stream}/scene``.

Usage::

    scene = FoxgloveScene(Robot.load(), hz=30)
    for record in scene.records("robot/ares/joint_states", state, log_ns):
        sink.write(record.topic, record.schema, record.data, ...)
"""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from shared.codec import JointState
from shared.recording.figures import FigurePlaces
from shared.recording.topics import Decoded
from shared.robot import Robot, quat_multiply, quat_rotate

TRANSFORMS = FrameTransforms.DESCRIPTOR.full_name  # "foxglove.FrameTransforms", the name Foxglove recognizes
SCENE = SceneUpdate.DESCRIPTOR.full_name  # "foxglove.SceneUpdate"
WORLD_FRAME = "world"
TOPIC_PREFIX = "foxglove/"
_CLASSES = {TRANSFORMS: FrameTransforms, SCENE: SceneUpdate}


@lru_cache(maxsize=None)
def schema_data(name: str) -> bytes:
    """The FileDescriptorSet of a Foxglove schema, what Foxglove expects as protobuf schema data."""
    return build_file_descriptor_set(_CLASSES[name]).SerializeToString()


def is_foxglove(schema: str) -> bool:
    return schema in _CLASSES


class FoxgloveScene:
    """Turns each stream's joint states into Foxglove records, at most ``hz`` poses per second of
    log time per stream (0: every frame)."""

    def __init__(self, robot: Robot, hz: float = 30.0, places: FigurePlaces | None = None,
                 max_streams: int = 8) -> None:
        self.robot = robot
        # a pose cost ~1 ms of Python when its message was built field by field (now ~0.05 ms): 50
        # streams at 30 Hz took more than a core, so only the first max_streams streams get a figure
        self.max_streams = max_streams
        self.skipped = 0  # frames of streams beyond max_streams (no figure; the joint states are recorded)
        self.period_ns = int(1e9 / hz) if hz > 0 else 0
        self.places = places or FigurePlaces()
        m = robot.model
        self._bodies = [m.body(i).name for i in range(m.nbody)]
        self._parents = m.body_parentid.copy()
        self._last_ns: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._pieces: dict[str, tuple[list[bytes], np.ndarray, dict]] = {}  # per figure: see _transform_pieces

    def due(self, topic: str, log_ns: int) -> bool:
        """Whether a frame on ``topic`` at ``log_ns`` may add records (else :meth:`records` gives
        none for it: the rate limit), so a caller can skip building its state."""
        last = self._last_ns.get(_figure(topic))
        return last is None or not 0 <= log_ns - last < self.period_ns

    def records(self, topic: str, state: JointState, log_ns: int) -> list[Decoded]:
        """The records a joint-state frame on ``topic`` adds: none (rate limit), its transforms, and
        before the first ones the figure's scene."""
        base = _figure(topic)
        last = self._last_ns.get(base)
        if last is not None and 0 <= log_ns - last < self.period_ns:
            return []
        if last is None and len(self._last_ns) >= self.max_streams:
            self.skipped += 1
            return []
        out = []
        if last is None:
            out.append(self._record(base, "scene", SCENE, self.scene(base, log_ns).SerializeToString(), log_ns, True))
        q = self.robot.joint_vector(state.names, state.positions)
        out.append(self._record(base, "transforms", TRANSFORMS, self.transforms(base, q, log_ns), log_ns, False))
        self._last_ns[base] = log_ns
        return out

    def _record(self, base: str, what: str, schema: str, data: bytes, log_ns: int, latched: bool) -> Decoded:
        topic = f"{TOPIC_PREFIX}{base}/{what}"
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        return Decoded(topic, schema, data, log_ns, seq & 0xFFFFFFFF, latched=latched)

    def frame(self, base: str, body: int) -> str:
        return base if body == 0 else f"{base}/{self._bodies[body]}"

    def local_poses(self, base: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every transform of a pose, the figure's root in ``world`` first, then each body in its
        parent's frame: translations (B, 3) and rotations (B, 4) as w, x, y, z."""
        pos, quat = self.robot.body_poses(q)
        parent = self._parents
        inverse = quat * np.array([1.0, -1.0, -1.0, -1.0])
        local_pos = quat_rotate(inverse[parent], pos - pos[parent])
        local_quat = quat_multiply(inverse[parent], quat)
        local_pos[0] = self.places.offset(base)
        local_quat[0] = (1.0, 0.0, 0.0, 0.0)
        return local_pos, local_quat

    def transforms(self, base: str, q: np.ndarray, stamp_ns: int) -> bytes:
        """The serialized ``foxglove.FrameTransforms`` of pose ``q`` (see :meth:`local_poses`; the
        frames as the module docstring says), stamped ``stamp_ns``.

        Written as protobuf wire format directly: building the message field by field cost ~9 µs
        a body, ~0.4 ms a pose, the recorder's largest cost after validation. Every scalar is
        written, zeros too (a parser reads the same message; tests/shared/test_recording_foxglove.py
        holds it equal to the one built with the protobuf API)."""
        local_pos, local_quat = self.local_poses(base, q)
        pieces = self._pieces.get(base)
        if pieces is None:
            pieces = self._pieces[base] = self._transform_pieces(base)
        ids, numbers, heads = pieces
        numbers["x"], numbers["y"], numbers["z"] = local_pos[:, 0], local_pos[:, 1], local_pos[:, 2]
        numbers["qw"] = local_quat[:, 0]
        numbers["qx"], numbers["qy"], numbers["qz"] = local_quat[:, 1], local_quat[:, 2], local_quat[:, 3]
        seconds, nanos = divmod(int(stamp_ns), 1_000_000_000)  # what Timestamp.FromNanoseconds sets
        inner = b"\x08" + _varint(seconds) + b"\x10" + _varint(nanos)
        stamp = b"\x0a" + _varint(len(inner)) + inner
        rows = numbers.tobytes()
        size = _NUMBERS.itemsize
        out = []
        for i, (frame_ids, head) in enumerate(zip(ids, heads.get(len(stamp)) or self._heads(base, len(stamp)))):
            out += (head, stamp, frame_ids, rows[i * size:(i + 1) * size])
        return b"".join(out)

    def _heads(self, base: str, stamp_size: int) -> list[bytes]:
        """Each transform's field tag and length, for a timestamp of ``stamp_size`` bytes (a few
        sizes ever: the varints of seconds and nanoseconds), made once per figure and size."""
        ids, _numbers, heads = self._pieces[base]
        made = heads[stamp_size] = [b"\x0a" + _varint(stamp_size + len(frame_ids) + _NUMBERS.itemsize)
                                    for frame_ids in ids]
        return made

    def _transform_pieces(self, base: str) -> tuple[list[bytes], np.ndarray, dict[int, list[bytes]]]:
        """A figure's constant parts: each transform's parent and child frame ids (fields 2, 3), the
        array its numbers go in (field tags and lengths already set), its heads (:meth:`_heads`)."""
        frames = [(WORLD_FRAME, base)] + [(self.frame(base, int(self._parents[b])), self.frame(base, b))
                                          for b in range(1, len(self._bodies))]
        ids = []
        for parent_frame, child_frame in frames:
            p, c = parent_frame.encode(), child_frame.encode()
            ids.append(b"\x12" + _varint(len(p)) + p + b"\x1a" + _varint(len(c)) + c)
        numbers = np.zeros(len(frames), dtype=_NUMBERS)
        for field, value in _NUMBER_TAGS.items():
            numbers[field] = value
        return ids, numbers, {}

    def scene(self, base: str, stamp_ns: int) -> SceneUpdate:
        """One entity per body with its geoms, in the body's frame (frame-locked: it moves with it)."""
        m = self.robot.model
        update = SceneUpdate()
        entities = {}
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            entity = entities.get(body)
            if entity is None:
                entity = entities[body] = update.entities.add()
                entity.timestamp.FromNanoseconds(stamp_ns)
                entity.frame_id = entity.id = self.frame(base, body)
                entity.frame_locked = True
            _add_geom(entity, m, g)
        return update


def _pose(prim, position, quat_wxyz) -> None:
    prim.pose.position.x, prim.pose.position.y, prim.pose.position.z = [float(v) for v in position]
    w, x, y, z = (float(v) for v in quat_wxyz)
    prim.pose.orientation.w, prim.pose.orientation.x, prim.pose.orientation.y, prim.pose.orientation.z = w, x, y, z


def _color(prim, rgba) -> None:
    prim.color.r, prim.color.g, prim.color.b, prim.color.a = (float(v) for v in np.clip(rgba, 0.0, 1.0))


def _add_geom(entity, m: mujoco.MjModel, g: int) -> None:
    """Geom ``g`` as Foxglove primitives in its body's frame (sizes are full extents, not halves)."""
    kind, size, pos, quat, rgba = int(m.geom_type[g]), m.geom_size[g], m.geom_pos[g], m.geom_quat[g], m.geom_rgba[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        prim = entity.cubes.add()
        _pose(prim, pos, quat)
        prim.size.x, prim.size.y, prim.size.z = (2 * size[:3]).tolist()
        _color(prim, rgba)
    elif kind in (int(mujoco.mjtGeom.mjGEOM_ELLIPSOID), int(mujoco.mjtGeom.mjGEOM_SPHERE)):
        prim = entity.spheres.add()
        _pose(prim, pos, quat)
        radii = size[:3] if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID else np.repeat(size[0], 3)
        prim.size.x, prim.size.y, prim.size.z = (2 * radii).tolist()
        _color(prim, rgba)
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:  # (other types: none in Ares; they are left out)
        radius, half = float(size[0]), float(size[1])
        prim = entity.cylinders.add()
        _pose(prim, pos, quat)
        prim.size.x = prim.size.y = 2 * radius
        prim.size.z = 2 * half
        prim.bottom_scale = prim.top_scale = 1.0
        _color(prim, rgba)
        axis = quat_rotate(quat, np.array([0.0, 0.0, 1.0]))
        for end in (-1.0, 1.0):
            cap = entity.spheres.add()
            _pose(cap, pos + end * half * axis, quat)
            cap.size.x = cap.size.y = cap.size.z = 2 * radius
            _color(cap, rgba)


# FrameTransform fields 4 (translation: Vector3 x, y, z) and 5 (rotation: Quaternion x, y, z, w), each
# a length-delimited submessage of fixed64 doubles: the same 67 bytes for every transform
_NUMBERS = np.dtype([("t_tag", "u1"), ("t_len", "u1"), ("x_tag", "u1"), ("x", "<f8"), ("y_tag", "u1"), ("y", "<f8"),
                     ("z_tag", "u1"), ("z", "<f8"), ("r_tag", "u1"), ("r_len", "u1"), ("qx_tag", "u1"), ("qx", "<f8"),
                     ("qy_tag", "u1"), ("qy", "<f8"), ("qz_tag", "u1"), ("qz", "<f8"), ("qw_tag", "u1"), ("qw", "<f8")])
_NUMBER_TAGS = {"t_tag": 0x22, "t_len": 27, "x_tag": 0x09, "y_tag": 0x11, "z_tag": 0x19,
                "r_tag": 0x2A, "r_len": 36, "qx_tag": 0x09, "qy_tag": 0x11, "qz_tag": 0x19, "qw_tag": 0x21}


def _varint(value: int) -> bytes:
    """A protobuf varint (negative int64s as their two's complement, ten bytes)."""
    value &= (1 << 64) - 1
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _figure(topic: str) -> str:
    """The figure a joint-state topic poses: its ``{source}/{stream}``."""
    src, stream = topic.split("/")[:2]
    return f"{src}/{stream}"
