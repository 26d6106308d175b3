"""The robot for Foxglove's 3D panel: schema names and encodings as Foxglove documents them, a
transform tree that puts every body and geom where MuJoCo has it, and an MCAP that the MCAP
project's protobuf reader decodes, with each figure's scene in every rotated file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from shared import ares
from shared.codec import JointState
from shared.recording import foxglove
from shared.recording.foxglove import FoxgloveScene
from shared.recording.mcap_sink import McapSink
from shared.recording.records import mcap_schema
from shared.robot import Robot, quat_multiply, quat_rotate

MODEL = Path(__file__).resolve().parents[2] / "models" / "robots" / "ares.xml"
RNG = np.random.default_rng(5)


def world_poses(transforms) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every frame's (position, quaternion w,x,y,z) in ``world``, by composing the transform tree."""
    edges = {t.child_frame_id: t for t in transforms}
    out = {"world": (np.zeros(3), np.array([1.0, 0, 0, 0]))}

    def pose(frame: str):
        if frame not in out:
            t = edges[frame]
            p_parent, q_parent = pose(t.parent_frame_id)
            q_local = np.array([t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z])
            p_local = np.array([t.translation.x, t.translation.y, t.translation.z])
            out[frame] = (p_parent + quat_rotate(q_parent, p_local), quat_multiply(q_parent, q_local))
        return out[frame]

    for child in edges:
        pose(child)
    return out


def test_schemas_are_foxgloves_own_with_the_names_and_encodings_it_documents():
    # docs.foxglove.dev, message schemas: "Protobuf | foxglove.FrameTransforms" (and SceneUpdate);
    # custom schema encodings: protobuf schema data is a binary FileDescriptorSet
    for name in ("foxglove.FrameTransforms", "foxglove.SceneUpdate"):
        schema = mcap_schema(name)
        assert (schema.encoding, schema.message_encoding) == ("protobuf", "protobuf")
        from google.protobuf.descriptor_pb2 import FileDescriptorSet

        files = {f.name for f in FileDescriptorSet.FromString(schema.data).file}
        assert f"foxglove/{name.split('.')[1]}.proto" in files and "google/protobuf/timestamp.proto" in files
    assert foxglove.TRANSFORMS == "foxglove.FrameTransforms" and foxglove.SCENE == "foxglove.SceneUpdate"


def reference_transforms(scene: FoxgloveScene, base: str, q: np.ndarray, stamp_ns: int) -> FrameTransforms:
    """The pose's message built with the protobuf API, field by field (what the recorder wrote
    before it wrote the wire format itself)."""
    local_pos, local_quat = scene.local_poses(base, q)
    msg = FrameTransforms()
    seconds, nanos = divmod(int(stamp_ns), 1_000_000_000)
    for b in range(len(local_pos)):
        t = msg.transforms.add()
        t.timestamp.seconds, t.timestamp.nanos = seconds, nanos
        t.parent_frame_id, t.child_frame_id = ("world", base) if b == 0 else (
            scene.frame(base, int(scene._parents[b])), scene.frame(base, b))
        t.translation.x, t.translation.y, t.translation.z = local_pos[b].tolist()
        t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z = local_quat[b].tolist()
    return msg


def test_the_written_transforms_read_as_the_message_the_protobuf_api_builds():
    scene = FoxgloveScene(Robot.load(MODEL), hz=0)
    for trial, stamp_ns in enumerate((0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, 2**62, -5)):
        q = RNG.uniform(-0.6, 0.6, ares.DOF_COUNT) if trial else np.zeros(ares.DOF_COUNT)
        for base in ("robot/ares", "mocap/ü_figure"):
            got = FrameTransforms.FromString(scene.transforms(base, q, stamp_ns))
            assert got == reference_transforms(scene, base, q, stamp_ns)
            assert len(got.transforms) == scene.robot.model.nbody  # the root and every body but world


def test_transform_tree_and_scene_put_every_geom_where_mujoco_has_it():
    robot = Robot.load(MODEL)
    scene = FoxgloveScene(Robot.load(MODEL), hz=0)
    q = RNG.uniform(-0.4, 0.4, ares.DOF_COUNT)
    for base, offset in (("robot/ares", np.zeros(3)), ("mocap/human", np.array([0.0, 1.2, 0.0]))):
        tree = world_poses(FrameTransforms.FromString(scene.transforms(base, q, 123)).transforms)
        pos, quat = robot.body_poses(q)
        for b in range(1, robot.model.nbody):
            p, r = tree[scene.frame(base, b)]
            np.testing.assert_allclose(p, pos[b] + offset, atol=1e-9)
            assert abs(abs(np.dot(r, quat[b])) - 1) < 1e-9
        # each primitive, placed by its entity's frame, lands on MuJoCo's geom (capsule ends on its axis)
        geom_pos, _ = robot.geom_poses(q)
        centres = []
        for entity in scene.scene(base, 123).entities:
            assert entity.frame_locked and entity.id == entity.frame_id and entity.timestamp.ToNanoseconds() == 123
            p, r = tree[entity.frame_id]
            for prim in [*entity.cubes, *entity.cylinders, *entity.spheres]:
                local = np.array([prim.pose.position.x, prim.pose.position.y, prim.pose.position.z])
                centres.append(p + quat_rotate(r, local))
        for g in range(robot.model.ngeom):
            distance = min(np.linalg.norm(c - (geom_pos[g] + offset)) for c in centres)
            assert distance < 1e-9, f"geom {g} has no primitive at its centre"
    assert sum(len(e.cubes) + len(e.cylinders) + len(e.spheres) for e in scene.scene("robot/ares", 0).entities) > 45


def test_records_come_at_the_pose_rate_with_the_scene_first_and_once():
    scene = FoxgloveScene(Robot.load(MODEL), hz=30)
    state = JointState(ares.DOF_NAMES, np.zeros(ares.DOF_COUNT), stamp=0.0)
    got = [scene.records("robot/ares/joint_states", state, t_ns) for t_ns in range(0, 1_000_000_000, 10_000_000)]
    topics = [r.topic for batch in got for r in batch]
    assert topics[0] == "foxglove/robot/ares/scene" and topics.count("foxglove/robot/ares/scene") == 1
    assert topics.count("foxglove/robot/ares/transforms") == 25  # 100 frames 10 ms apart at ≤ 30 Hz: every 4th
    first = got[0]
    assert first[0].latched and not first[1].latched and first[1].schema == "foxglove.FrameTransforms"
    assert [r.topic for r in scene.records("mocap/human/joint_states", state, 0)] == [
        "foxglove/mocap/human/scene", "foxglove/mocap/human/transforms"]


def test_due_says_beforehand_whether_a_frame_adds_records():
    """The recorder skips building a frame's state when due() is False: records() gives none then."""
    scene = FoxgloveScene(Robot.load(MODEL), hz=30, max_streams=2)
    state = JointState(ares.DOF_NAMES, np.zeros(ares.DOF_COUNT), stamp=0.0)
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.integers(0, 30_000_000, 400))
    added = 0
    for t_ns, figure in zip(times.tolist(), rng.choice(["robot/ares", "mocap/a", "mocap/b"], 400).tolist()):
        topic = f"{figure}/joint_states"
        due = scene.due(topic, t_ns)
        records = scene.records(topic, state, t_ns)
        assert due or not records
        added += bool(records)
    assert 0 < added < 400 and scene.skipped > 0  # the rate limit and the stream bound both acted


def test_mcap_decodes_with_the_protobuf_reader_and_every_file_has_the_scene(tmp_path):
    scene = FoxgloveScene(Robot.load(MODEL), hz=0)
    sink = McapSink(tmp_path / "f.mcap", chunk_bytes=32 * 1024, rotate_bytes=60_000, compression="none")
    for i in range(40):
        q = np.full(ares.DOF_COUNT, 0.01 * i)
        for rec in scene.records("robot/ares/joint_states", JointState(ares.DOF_NAMES, q, stamp=0.01 * i), 10**9 + i):
            sink.write(rec.topic, rec.schema, rec.data, log_ns=10**9 + i, publish_ns=rec.publish_ns,
                       sequence=rec.sequence, latched=rec.latched)
    sink.close()
    files = sink.stats.files
    assert len(files) >= 2
    for path in files:
        with open(path, "rb") as fh:
            decoded = list(make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
        scenes = [msg for schema, channel, _, msg in decoded if schema.name == "foxglove.SceneUpdate"]
        transforms = [msg for schema, channel, _, msg in decoded if schema.name == "foxglove.FrameTransforms"]
        assert len(scenes) == 1 and len(scenes[0].entities) == 45, path  # every body, in every file
        assert transforms and len(transforms[0].transforms) == 46  # the root and 45 bodies
        assert all(channel.message_encoding == "protobuf" for _, channel, _, _ in decoded)
