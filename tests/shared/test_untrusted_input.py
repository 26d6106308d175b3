"""Property tests (hypothesis) of every decoder and request parser fed by the bus or a file: for
any input, either a specific error of the decoder's own type, or a value inside shared.limits —
never another exception, never a rejected value passed on (issue 13, "untrusted input everywhere").

Examples are derandomized (tests/conftest.py sets the profile), so a run is reproducible.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared import ares, keys, limits, ros2
from shared.codec import (CodecError, JointCommand, JointState, LayoutRegistry, decode_joint_command,
                          decode_joint_state, decode_message, encode_joint_command, encode_joint_state, encode_message)
from shared.credentials import CredentialsError, parse_line, read_dictionary
from shared.messages import MESSAGE_TYPES, PerformRequest, RecognitionResult
from shared.recording.records import RECORD_TYPES
from shared.recording.topics import PATTERNS, Decoder
from shared.streams import LayoutMapper, decode_block, decode_single, split_segments, StreamState

# ----------------------------------------------------------------------------------- strategies
#: Values an attacker would pick for a float field: the edges of every check.
HOSTILE_FLOATS = st.sampled_from([0.0, -0.0, -1.0, 1e-320, 1.0, 1e300, -1e300, math.inf, -math.inf, math.nan,
                                  limits.MAX_TIME_S, limits.MAX_TIME_S * (1 + 1e-15), 2.0**63, 2.0**64])
FLOATS = st.one_of(HOSTILE_FLOATS, st.floats(allow_nan=True, allow_infinity=True))
HOSTILE_INTS = st.sampled_from([0, -1, 1, 2**31, 2**53 - 1, 2**53, 2**62, 2**63 - 1, -(2**63)])
INTS = st.one_of(HOSTILE_INTS, st.integers(-(2**63), 2**63 - 1))


def mutations(data: bytes) -> st.SearchStrategy[bytes]:
    """Bit flips, truncations, insertions and overwrites of a valid payload."""
    n = len(data)
    flip = st.tuples(st.integers(0, n - 1), st.integers(0, 7)).map(
        lambda t: data[:t[0]] + bytes([data[t[0]] ^ (1 << t[1])]) + data[t[0] + 1:])
    cut = st.integers(0, n).map(lambda k: data[:k])
    insert = st.tuples(st.integers(0, n), st.binary(min_size=1, max_size=16)).map(lambda t: data[:t[0]] + t[1] + data[t[0]:])
    overwrite = st.tuples(st.integers(0, max(0, n - 8)), st.binary(min_size=8, max_size=8)).map(
        lambda t: data[:t[0]] + t[1] + data[t[0] + 8:])
    return st.one_of(flip, cut, insert, overwrite)


def frames(draw_kind: str = "state"):
    """Valid joint frames of the Ares layout or of small random layouts, names inline or not."""
    names = st.one_of(st.just(ares.DOF_NAMES),
                      st.lists(st.text("abcdefghij_xyz", min_size=1, max_size=12), min_size=1, max_size=6,
                               unique=True).map(tuple))

    @st.composite
    def build(draw):
        ns = draw(names)
        q = np.array(draw(st.lists(st.floats(-3.2, 3.2), min_size=len(ns), max_size=len(ns))))
        stamp = draw(st.floats(0.0, limits.MAX_TIME_S))
        seq = draw(st.integers(0, limits.MAX_SEQ))
        inline = draw(st.booleans()) or ns != ares.DOF_NAMES
        if draw_kind == "state":
            v = None if draw(st.booleans()) else np.zeros(len(ns))
            return encode_joint_state(JointState(ns, q, v, stamp=stamp, seq=seq, stream="s", source="f.bvh"),
                                      names_inline=inline)
        return encode_joint_command(JointCommand(ns, q, stamp=stamp, seq=seq, stream="s"), names_inline=inline)
    return build()


def fresh(max_layouts: int = 4) -> LayoutRegistry:
    """A registry as a new process has it: the robot's layout known, nothing announced yet."""
    registry = LayoutRegistry(max_layouts)
    registry.register(ares.DOF_NAMES, pin=True)
    return registry


def assert_within_limits(js) -> None:
    assert limits.time_ok(js.stamp) and limits.seq_ok(js.seq)
    assert len(js.names) <= limits.MAX_JOINTS and all(0 < len(n) <= limits.MAX_NAME_CHARS for n in js.names)
    assert len(js.stream.encode()) <= limits.MAX_NAME_CHARS and len(js.source.encode()) <= limits.MAX_SOURCE_BYTES
    assert np.isfinite(js.positions).all() and js.positions.shape == (len(js.names),)


# ----------------------------------------------------------------------------- binary joint frames
@given(st.one_of(st.binary(max_size=2048), frames("state").flatmap(mutations), frames("command").flatmap(mutations)))
def test_joint_frame_decoders_raise_codec_errors_only(payload):
    for decode in (decode_joint_state, decode_joint_command):
        registry = fresh()
        try:
            js = decode(payload, registry)
        except CodecError:
            continue
        assert_within_limits(js)
        assert len(registry) <= 1 + 4


@given(frames("state"))
def test_valid_joint_states_round_trip(payload):
    js = decode_joint_state(payload, fresh())
    again = encode_joint_state(js, names_inline=True)
    back = decode_joint_state(again, fresh())
    assert back.names == js.names and back.seq == js.seq and back.stamp == js.stamp
    np.testing.assert_array_equal(back.positions, js.positions)


@given(st.lists(st.one_of(frames("state"), frames("state").flatmap(mutations)), min_size=1, max_size=12))
def test_block_and_single_decoders_accept_exactly_what_the_codec_accepts(payloads):
    """The fast paths (shared.streams) never let through a frame the codec rejects, nor the reverse."""
    dofs = ares.DOF_NAMES[:6]
    ok_codec = []
    for p in payloads:
        try:
            js = decode_joint_state(p, fresh())
        except CodecError:
            ok_codec.append(None)
            continue
        have = set(js.names)
        ok_codec.append((js.seq, js.stamp) if all(d in have for d in dofs) else None)
    for p, want in zip(payloads, ok_codec):
        mapper = LayoutMapper(dofs, fresh())
        try:
            seq, stamp, q = decode_single(p, mapper)
            got = (seq, stamp)
            assert limits.time_ok(stamp) and limits.seq_ok(seq) and np.isfinite(q).all()
        except CodecError:
            got = None
        # a frame without inline names of an unannounced layout is rejected by both (fresh registries)
        assert got == want, (got, want)
    mapper = LayoutMapper(dofs, fresh())
    block = decode_block(payloads, mapper)
    accepted = [w for w in ok_codec if w is not None]
    # the block path shares one registry over the run: a layout announced earlier in it may let a
    # later frame without names through, so it accepts at least what the per-frame codec did
    assert len(block) >= len(accepted)
    assert all(limits.time_ok(t) and limits.seq_ok(s) for s, t in zip(block.seq.tolist(), block.stamp.tolist()))
    assert np.isfinite(block.positions).all()
    assert len(block) + sum(b.count for b in block.bad) == len(payloads)  # every frame accounted for


@given(st.lists(st.integers(0, limits.MAX_SEQ), min_size=1, max_size=20))
def test_seq_gaps_count_only_plausible_losses(seqs):
    state = StreamState("mocap", "x")
    arr = np.array(seqs, dtype=np.int64)
    _, missing = split_segments(state, arr, np.arange(len(seqs), dtype=np.float64))
    steps = np.diff(arr)
    assert 0 <= missing <= limits.MAX_SEQ_GAP * len(seqs)
    assert state.seq_jumps == int((steps - 1 > limits.MAX_SEQ_GAP).sum())


# ----------------------------------------------------------------------------------- JSON messages
JSON_SCALARS = st.one_of(st.none(), st.booleans(), INTS, st.floats(allow_nan=False, allow_infinity=False),
                         HOSTILE_FLOATS.filter(math.isfinite), st.text(max_size=80),
                         st.sampled_from(["jab", "a" * 65, "x" * 2000, "started", "finished"]))
JSON_VALUES = st.recursive(JSON_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                                 st.dictionaries(st.text(max_size=12), inner, max_size=5)),
                           max_leaves=25)


def model_like(cls) -> st.SearchStrategy[dict]:
    """Objects with the model's own field names (so validation goes deep), any values."""
    fields = list(cls.model_fields)
    return st.dictionaries(st.sampled_from(fields + ["extra"]), JSON_VALUES, max_size=len(fields) + 1)


def check_message(msg) -> None:
    """A decoded message is inside shared.limits: every time a time, every name short."""
    data = msg.model_dump()
    for name in ("sim_time", "stamp", "wall_time", "start_time", "uptime_s"):
        if data.get(name) is not None:
            assert limits.time_ok(data[name]), (name, data[name])
    for name in ("source", "stream", "primitive", "service"):
        if isinstance(data.get(name), str):
            assert len(data[name]) <= limits.MAX_NAME_CHARS
    if isinstance(data.get("seq"), int):
        assert limits.seq_ok(data["seq"])
    for name in ("detail", "reason"):
        if isinstance(data.get(name), str):
            assert len(data[name]) <= limits.MAX_DETAIL_CHARS


@pytest.mark.parametrize("name", sorted(MESSAGE_TYPES))
@settings(max_examples=150)
@given(data=st.data())
def test_message_decoders_raise_codec_errors_only(name, data):
    cls = MESSAGE_TYPES[name]
    raw = data.draw(st.one_of(model_like(cls).map(lambda d: json.dumps(d).encode()),
                              st.binary(max_size=200),
                              JSON_VALUES.map(lambda v: json.dumps(v).encode()),
                              st.integers(30, 3000).map(lambda d: b'{"a": ' + b"[" * d + b"]" * d + b"}")))
    try:
        msg = decode_message(cls, raw)
    except CodecError:
        return
    check_message(msg)
    assert decode_message(cls, encode_message(msg)) == msg  # what decodes re-encodes to the same


@given(JSON_VALUES, st.integers(0, 60))
def test_json_depth_check_measures_nesting_exactly(value, extra):
    text = json.dumps(value)
    wrapped = "[" * extra + text + "]" * extra

    def depth(v) -> int:
        if isinstance(v, list):
            return 1 + max((depth(x) for x in v), default=0)
        if isinstance(v, dict):
            return 1 + max((depth(x) for x in v.values()), default=0)
        return 0
    true = depth(json.loads(wrapped))
    assert limits.json_depth_ok(wrapped) == (true <= limits.MAX_JSON_DEPTH)


# ------------------------------------------------------------------------------- the recorder's decoder
@settings(max_examples=300)
@given(st.sampled_from([p.replace("*", "x") for p, _ in PATTERNS] + ["robot/ares/joint_states", "unheard/of"]),
       st.one_of(st.binary(max_size=600), frames("state").flatmap(mutations),
                 model_like(RecognitionResult).map(lambda d: json.dumps(d).encode())))
def test_recorder_decoder_turns_anything_into_one_record(key, payload):
    rec = Decoder().decode(key, payload, recv_ns=1_700_000_000_000_000_000)
    assert 0 <= rec.publish_ns < 2**64 and 0 <= rec.sequence < 2**32
    if rec.schema == ros2.JOINT_STATE:  # joint frames are recorded as CDR sensor_msgs/JointState
        stamp, names, _, _ = ros2.decode_joint_state(rec.data)
        assert limits.time_ok(stamp) and all(len(n) <= limits.MAX_NAME_CHARS for n in names)
    else:
        decode_message(RECORD_TYPES[rec.schema], rec.data)  # what goes into MCAP validates as its schema
    assert (rec.error is None) == (not rec.topic.startswith("_raw/"))


# ---------------------------------------------------------------------------------- request parsers
@pytest.fixture(scope="module")
def controller():
    from shared.control.controller import Controller
    from shared.control.posture import DefensivePosture, Posture
    from shared.control.primitive_module import PrimitiveModule
    from shared.primitive import PRIMITIVES_DIR, Primitive

    guard = Posture.load(PRIMITIVES_DIR / "guard.json")
    q = guard.vector(ares.DOF_NAMES)
    modules = {n: PrimitiveModule(Primitive.load(PRIMITIVES_DIR / f"{n}.json"), q, ares.DOF_NAMES)
               for n in ("jab", "shield")}
    return Controller(modules, DefensivePosture(q, guard.tolerance_rad, guard.mask(ares.DOF_NAMES)), ares.DOF_COUNT,
                      max_queue=10_000)


@settings(max_examples=300)
@given(payload=st.one_of(model_like(PerformRequest).map(lambda d: json.dumps(d).encode()),
                         st.builds(lambda p, i: json.dumps({"primitive": p, "id": i}).encode(),
                                   st.sampled_from(["jab", "shield", "kick", "j" * 5000]), st.text(max_size=300)),
                         st.binary(max_size=300), st.none(),
                         st.integers(30, 3000).map(lambda d: b'{"primitive": "jab", "params": ' + b"[" * d + b"]" * d + b"}")))
def test_perform_requests_always_get_a_reply_within_limits(controller, payload):
    out = controller.submit(payload)
    reply = out.reply
    assert reply.accepted or reply.code is not None
    assert len(reply.primitive) <= limits.MAX_NAME_CHARS and len(reply.id) <= limits.MAX_ID_CHARS
    assert reply.reason is None or len(reply.reason) <= limits.MAX_DETAIL_CHARS
    for event in out.events:
        check_message(event)
        decode_message(type(event), encode_message(event))
    controller.director.drain()


@pytest.fixture(scope="module")
def physics():
    from shared.physics import Physics

    return Physics.load()


@settings(max_examples=200)
@given(names=st.lists(st.one_of(st.sampled_from(ares.DOF_NAMES), st.text(max_size=8)), max_size=6),
       values=st.lists(FLOATS, min_size=6, max_size=6), gains=st.one_of(st.none(), st.lists(FLOATS, min_size=6, max_size=6)))
def test_simulator_command_check_rejects_or_returns_targets_within_limits(physics, names, values, gains):
    from shared.physics import CommandError

    n = len(names)
    cmd = JointCommand(tuple(names), np.array(values[:n]), kp=None if gains is None else np.array(gains[:n]))
    try:
        update = physics.validate(cmd)
    except CommandError as exc:
        assert exc.code in {"empty", "unknown_joint", "duplicate_joint", "wrong_length", "nan", "out_of_limits", "bad_gain"}
        return
    lo, hi = physics.limits[update.index, 0], physics.limits[update.index, 1]
    assert np.isfinite(update.positions).all() and ((update.positions >= lo - 1e-9) & (update.positions <= hi + 1e-9)).all()
    assert update.kp is None or (np.isfinite(update.kp).all() and (update.kp > 0).all())


@given(st.text(max_size=120))
def test_credential_lines_parse_or_say_why(line):
    try:
        user, password = parse_line(line, "x")
    except CredentialsError:
        return
    assert parse_line(f"{user}:{password}", "x") == (user, password) and password and ":" not in user


@given(st.lists(st.text(max_size=40), max_size=6))
def test_user_dictionaries_parse_or_name_the_bad_line(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("dict") / "users.txt"
    path.write_text("\n".join(lines), encoding="utf-8")
    try:
        users = read_dictionary(path)
    except CredentialsError as exc:
        assert str(path) in str(exc)
        return
    assert all(u and p for u, p in users.items())


@given(st.text(max_size=80))
def test_key_chunks_and_stream_keys(text):
    try:
        assert keys.chunk(text) == text and len(text) <= limits.MAX_NAME_CHARS
    except ValueError:
        pass
    try:
        source, stream = keys.stream_of(text)
        assert text == f"{source}/{stream}/joint_states"
    except ValueError:
        pass


# ------------------------------------------------------------------------------------ mocap files
def _bvh(rows: int = 3) -> str:
    return ("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
            "Yrotation\n  JOINT Arm\n  {\n    OFFSET 1 0 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n"
            "    {\n      OFFSET 2 0 0\n    }\n  }\n}\nMOTION\nFrames: %d\nFrame Time: 0.04\n" % rows
            + "".join("0 0 0 10 20 30 %d 0 0\n" % k for k in range(rows)))


@settings(max_examples=150)
@given(mutations(_bvh().encode()))
def test_bvh_reader_raises_format_errors_only(tmp_path_factory, data):
    from shared.mocap import MocapFormatError, read_motion

    path = tmp_path_factory.mktemp("bvh") / "m.bvh"
    path.write_bytes(data)
    try:
        motion = read_motion(path)
    except MocapFormatError as exc:
        assert "m.bvh" in str(exc)
        return
    assert motion.frame_time > 0 and np.isfinite(motion.local_quats).all() and motion.frame_count >= 0


def test_profile_is_reproducible():
    """The suite's hypothesis profile: derandomized (same examples every run), no deadline (shared CPUs)."""
    current = settings()
    assert current.derandomize and current.deadline is None


@settings(max_examples=100)
@given(st.data())
def test_model_files_raise_their_file_errors_only(tmp_path_factory, data):
    """Primitive, posture and skeleton files go through one loader (shared.jsonmodel)."""
    from shared.control.posture import Posture, PostureFileError
    from shared.jsonmodel import parse_json_model
    from shared.primitive import PRIMITIVES_DIR, Primitive, PrimitiveFileError

    cls, error, path = data.draw(st.sampled_from([(Primitive, PrimitiveFileError, PRIMITIVES_DIR / "shield.json"),
                                                  (Posture, PostureFileError, PRIMITIVES_DIR / "guard.json")]))
    text = data.draw(mutations(path.read_bytes()))
    try:
        parse_json_model(cls, text, str(path), error)
    except error as exc:
        assert str(path) in str(exc)
    target = tmp_path_factory.mktemp("model") / path.name  # and the same bytes as a file, through the loader
    target.write_bytes(text)
    try:
        cls.load(target)
    except error as exc:
        assert str(target) in str(exc)
