"""Rerun side of the recorder: entity paths, posed robot geoms, blueprint, a valid .rrd."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from shared import ares
from shared.codec import JointState, encode_joint_state, encode_message
from shared.messages import ControllerEvent, DecisionEvent, Prediction, RecognitionBatch, RecognitionResult
import rerun.blueprint as rrb

from shared.recording.rerun_log import (LEGEND_ROOM_S, PLOT_WINDOW_S, TIMELINE, RerunLogger, blueprint,
                                         load_primitive_dofs, open_recording, predicted_path)
from shared.recording.rerun_robot import RobotGeoms
from shared.recording.topics import Decoder

REPO = Path(__file__).resolve().parents[2]
RERUN = Path(sys.executable).parent / "rerun"
MODEL = REPO / "models" / "robots" / "ares.xml"


def entity_paths(rrd: Path) -> set[str]:
    """Entity paths in an .rrd, from ``rerun rrd print`` (one line per chunk: '... - /path - ...')."""
    out = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, check=True).stdout
    return {"/" + line.split(" - /")[1].split(" ")[0] for line in out.splitlines() if " - /" in line}


def scalar_row_counts(rrd: Path) -> dict[str, int]:
    """Scalar rows per entity path in an .rrd, from ``rerun rrd print`` (one line per chunk:
    'Chunk(…) with N rows (…) - /path - data columns: [Scalars:scalars]')."""
    out = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, check=True).stdout
    counts: dict[str, int] = {}
    for line in out.splitlines():
        if " - /" in line and "Scalars:scalars" in line:
            path = "/" + line.split(" - /")[1].split(" ")[0]
            counts[path] = counts.get(path, 0) + int(line.split(" with ")[1].split(" rows")[0])
    return counts


def scalar_rows(rrd: Path) -> dict[str, list[dict[str, str]]]:
    """Every scalar row in an .rrd by entity path, from ``rerun rrd print -vvv`` (its tables: one
    dict per row, column name -> cell text), in the order the chunks were written."""
    out = subprocess.run([str(RERUN), "rrd", "print", "-vvv", str(rrd)], capture_output=True, text=True,
                         check=True).stdout
    rows: dict[str, list[dict[str, str]]] = {}
    for chunk in out.split("\nChunk(")[1:]:
        if "Scalars:scalars" not in chunk:
            continue
        path = "/" + chunk.split("\n", 1)[0].split(" - /")[1].split(" ")[0]
        lines = [line.split("│")[2] for line in chunk.splitlines() if line.startswith("│ │ ") and line.count("│") >= 4]
        names = [c.strip() for c in next(line for line in lines if "RowId" in line).split("┆")]
        for line in lines:
            if line.strip().startswith("row_"):
                rows.setdefault(path, []).append(dict(zip(names, (c.strip() for c in line.split("┆")))))
    return rows


def duration_s(iso: str) -> float:
    """Seconds of a short ISO 8601 duration as ``rerun rrd print`` shows it ('P0D', 'PT0.05S')."""
    if iso == "P0D":
        return 0.0
    assert iso.startswith("PT") and iso.endswith("S"), iso
    return float(iso[2:-1])


def views(container) -> list:
    """Every view in a blueprint container tree, depth first."""
    out = []
    for item in getattr(container, "contents", None) or []:
        out += views(item) if hasattr(item, "kind") else [item]
    return out


def test_geoms_follow_the_mujoco_pose():
    geoms = RobotGeoms.load(MODEL)
    q = np.random.default_rng(3).uniform(-0.5, 0.5, ares.DOF_COUNT)
    pos, rot = geoms.robot.geom_poses(q)
    quats = geoms.geom_quaternions()  # (x, y, z, w)
    for g in range(len(pos)):
        expected = np.empty(4)
        mujoco.mju_mat2Quat(expected, rot[g].reshape(-1))  # (w, x, y, z)
        assert abs(abs(np.dot(expected[[1, 2, 3, 0]], quats[g])) - 1) < 1e-9
    # a subset of names poses only those DOFs (the rest at zero), in any order
    names = ("r_elbow_z", "r_shoulder_y")
    q2 = geoms.joint_vector(names + ("not_a_dof",), np.array([1.0, -0.5, 9.0]))
    assert q2[ares.DOF_NAMES.index("r_elbow_z")] == 1.0 and q2[ares.DOF_NAMES.index("r_shoulder_y")] == -0.5
    assert np.count_nonzero(q2) == 2


def test_predicted_path_is_the_effector_under_the_predicted_angles():
    geoms = RobotGeoms.load(MODEL)
    q0 = geoms.robot.zero()
    q0[ares.DOF_NAMES.index("spine_20_z")] = 0.3  # a DOF the prediction leaves out keeps its value
    rows = [[0.0, 0.0], [0.5, -0.8]]
    dofs = ["r_shoulder_y", "r_elbow_z"]
    got = predicted_path(geoms.robot, q0, dofs, rows, "r_fist")
    for row, point in zip(rows, got):
        q = q0.copy()
        q[[ares.DOF_NAMES.index(d) for d in dofs]] = row
        np.testing.assert_allclose(point, geoms.robot.site_position("r_fist", q), atol=1e-12)
    assert np.linalg.norm(got[1] - got[0]) > 0.05  # the fist moves
    assert predicted_path(geoms.robot, None, dofs, [[0.1]], "r_fist") is None  # rows do not match dofs
    assert predicted_path(geoms.robot, None, dofs, rows, "no_such_site") is None


def test_primitive_dofs_are_read_from_the_model_files():
    dofs = load_primitive_dofs(REPO / "models" / "primitives")
    assert {"jab", "hook", "elbow", "shield", "uppercut"} <= set(dofs)
    assert all(d in ares.DOF_NAMES for names in dofs.values() for d in names)
    assert "guard" not in dofs  # a posture file, not a primitive


def values(archetype, component: str) -> list:
    return getattr(archetype, component).as_arrow_array().to_pylist()


def test_blueprint_has_a_probability_plot_per_stream_with_a_0_1_axis_and_room_for_its_legend():
    bp = blueprint([("robot", "ares"), ("mocap", "cmu")], ["jab", "hook"])
    all_views = views(bp.root_container)
    origins = [str(v.origin) for v in all_views]
    assert sorted(o for o in origins if o.startswith("/recognition/")) == ["/recognition/mocap/cmu", "/recognition/robot/ares"]
    assert "/world" in origins and "/log" in origins
    assert sum(o.startswith("/joints/") for o in origins) == 4
    window = PLOT_WINDOW_S * 1e9
    for view in all_views:
        if not str(view.origin).startswith(("/recognition/", "/joints/")):
            continue
        props = view.properties
        # data from the last PLOT_WINDOW_S up to the cursor; the axis runs LEGEND_ROOM_S past it, where
        # the legend (right top) has nothing under it
        assert values(props["VisibleTimeRanges"], "ranges") == [
            {"timeline": TIMELINE, "range": {"start": -window, "end": 0}}]
        assert values(props["TimeAxis"], "view_range") == [{"start": -window, "end": LEGEND_ROOM_S * 1e9}]
        assert values(props["PlotLegend"], "corner") == [rrb.components.Corner2D.RightTop.value]
        if str(view.origin).startswith("/recognition/"):
            (low, high), = values(props["ScalarAxis"], "range")
            assert -0.05 <= low < 0 and 1 < high <= 1.1 and values(props["ScalarAxis"], "zoom_lock") == [True]
    scene = next(v for v in all_views if str(v.origin) == "/world")
    eye = scene.properties["EyeControls3D"]
    (x, y, z), = values(eye, "position")
    assert x > 1.5 and y < -1.0 and 1.0 < z < 2.0  # in front of the robot (it faces +x), on its right (-y)
    assert bp.time_panel.timeline == TIMELINE  # the one timeline robot and mocap figures share


def test_rrd_holds_the_expected_entities(tmp_path):
    rrd = tmp_path / "t.rrd"
    rec = open_recording(rrd=str(rrd))
    logger = RerunLogger(rec, primitives={"jab": ["r_shoulder_x", "r_elbow_z"]}, robot_model=MODEL, robot_hz=0,
                         effectors={"jab": "r_fist"})
    rec.send_blueprint(logger.blueprint())
    dec = Decoder()
    now = time.time_ns()
    for i in range(20):
        pos = np.full(ares.DOF_COUNT, 0.01 * i)
        for key, stream in (("robot/ares/joint_states", "ares"), ("mocap/cmu_02_05/joint_states", "cmu_02_05")):
            payload = encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=0.01 * i, seq=i, stream=stream))
            logger.log(dec.decode(key, payload, now), now + i)
        res = RecognitionResult(source="mocap", stream="cmu_02_05", primitive="jab", seq=i, stamp=0.01 * i,
                                probability=i / 20, log_likelihood_ratio=0.0, decision=i > 10, phase=0.5, n=2, frames=i)
        logger.log(dec.decode("recognition/mocap/cmu_02_05/jab", encode_message(res), now), now + i)
    for payload, key in [
        (encode_message(ControllerEvent(kind="started", id="j", primitive="jab", sim_time=0.05)), "robot/ares/events"),
        (encode_message(DecisionEvent(source="robot", stream="ares", primitive="jab", seq=3, stamp=0.03, decision=True,
                                      probability=0.8)), "recognition/robot/ares/jab/events"),
        (b"junk", "robot/ares/events"),
        (encode_message(Prediction(source="robot", stream="ares", primitive="jab", seq=5, stamp=0.05, params=[0.4, 0, 1.4],
                                   phase=0.3, residual_rad=0.01, dofs=["r_shoulder_x", "r_elbow_z"], times=[0.1, 0.2, 0.3],
                                   positions=[[0.1, 0.2], [0.2, 0.4], [0.3, 0.6]])), "prediction/robot/ares/jab"),
    ]:
        logger.log(dec.decode(key, payload, now), now)
    logger.flush(force=True)
    assert ("mocap", "cmu_02_05") in logger.streams  # a new stream got its lane
    rec.flush()
    rec.disconnect()
    proc = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    paths = entity_paths(rrd)
    expected = {
        "/world/robot/ares/boxes", "/world/robot/ares/capsules", "/world/robot/ares/ellipsoids",
        "/world/mocap/cmu_02_05/boxes", "/world/mocap/cmu_02_05",
        "/joints/robot/ares/jab", "/joints/mocap/cmu_02_05/jab", "/recognition/mocap/cmu_02_05/jab",
        "/recognition/mocap/cmu_02_05/threshold",
        "/log/events/ares", "/log/decisions/robot/ares", "/log/raw", "/world/robot/ares/prediction/jab",
    }
    assert expected <= paths, expected - paths
    # never an unposed pile: a figure's shapes are logged with its first pose, on the shared timeline,
    # not as static data (which would show every geom at the origin wherever the figure has no pose)
    chunks = subprocess.run([str(RERUN), "rrd", "print", "-vv", str(rrd)], capture_output=True, text=True,
                            check=True).stdout.split("Chunk(")
    shapes = [c for c in chunks if " - /world/" in c.split("\n", 1)[0] and ("half_sizes" in c or ":lengths" in c)]
    assert len(shapes) >= 6, len(shapes)  # boxes, capsules, ellipsoids of both figures
    assert all(f"index_name: {TIMELINE}" in c for c in shapes), [c.split("\n", 1)[0] for c in shapes
                                                                if f"index_name: {TIMELINE}" not in c]


def batch(stream: str, counter: int, stamps: list[float], probability: list[list[float]]) -> RecognitionBatch:
    t = len(stamps)
    return RecognitionBatch(source="mocap", stream=stream, instance="all", model="tracking", primitives=["jab", "hook"],
                            counter=counter, seq=[round(100 * s) for s in stamps], stamp=stamps,
                            frames=[round(100 * s) + 1 for s in stamps], probability=probability,
                            log_likelihood_ratio=[[0.0, 0.0]] * t, decision=[[p[0] > 0.5, p[1] > 0.5] for p in probability],
                            phase=[[0.5, 0.5]] * t)


def test_a_batch_draws_each_primitives_lane_and_the_streams_results_are_then_not_drawn_again(tmp_path):
    """A RecognitionBatch of T frames x 2 primitives: the same lanes (and threshold) as per-primitive
    results, one row per frame, in a few send_columns calls; per-primitive results of a stream whose
    batches are drawn are skipped (the classifier publishes both while something subscribes to the
    per-primitive keys), those of a stream without batches are drawn."""
    rrd = tmp_path / "b.rrd"
    rec = open_recording(rrd=str(rrd))
    logger = RerunLogger(rec, primitives={"jab": ["r_elbow_z"], "hook": ["r_shoulder_y"]})
    dec = Decoder()
    now = time.time_ns()
    first = [[0.1 * i, 1 - 0.1 * i] for i in range(5)]
    second = [[0.9, 0.05], [0.95, 0.02], [0.97, 0.01]]
    logger.log(dec.decode("recognition/mocap/s", encode_message(batch("s", 1, [0.01 * i for i in range(5)], first)), now),
               now)
    logged = logger.logged
    for i, (p_jab, _) in enumerate(first):  # the same frames' per-primitive results: already drawn
        res = RecognitionResult(source="mocap", stream="s", primitive="jab", seq=i, stamp=0.01 * i, probability=p_jab,
                                log_likelihood_ratio=0.0, decision=False, phase=0.5, n=1, frames=i + 1)
        logger.log(dec.decode("recognition/mocap/s/jab", encode_message(res), now), now)
        other = res.model_copy(update={"stream": "alone"})  # a stream with no batch: its results are drawn
        logger.log(dec.decode("recognition/mocap/alone/jab", encode_message(other), now), now)
    assert logger.logged == logged + 5
    later = now + 20_000_000  # the next batch 20 ms later, its frames 10 ms apart
    logger.log(dec.decode("recognition/mocap/s", encode_message(batch("s", 2, [0.05, 0.06, 0.07], second)), later), later)
    logger.flush(force=True)
    rec.flush()
    rec.disconnect()
    rows = scalar_rows(rrd)
    for j, primitive in enumerate(("jab", "hook")):
        got = rows[f"/recognition/mocap/s/{primitive}"]
        assert [float(r["Scalars:scalars"].strip("[]")) for r in got] == [p[j] for p in first + second]
        assert [duration_s(r["source_time"]) for r in got] == pytest.approx([0.01 * i for i in range(8)], abs=1e-9)
        walls = [np.datetime64(r["wall_time"]).astype("datetime64[ns]").astype(np.int64) for r in got]
        # the first batch's frames at its log time (nothing before it), the second's spread back over
        # the 20 ms since the first, by their stamps' 10 ms differences
        assert walls[:5] == [now] * 5 and walls[5:] == [now, now + 10_000_000, later], walls
    assert len(rows["/recognition/mocap/alone/jab"]) == 5
    assert scalar_row_counts(rrd)["/recognition/mocap/s/jab"] == 8
    assert {"/recognition/mocap/s/threshold", "/recognition/mocap/alone/threshold"} <= set(rows)
    assert ("mocap", "s") in logger.streams and ("mocap", "alone") in logger.streams


def test_prediction_is_drawn_beside_the_observed_effector_path(tmp_path):
    """A movement being predicted: its predicted path and end point, and the effector's observed
    path from the stream's poses since the movement began, all in the .rrd."""
    rrd = tmp_path / "p.rrd"
    rec = open_recording(rrd=str(rrd))
    logger = RerunLogger(rec, primitives={"jab": ["l_shoulder_x", "l_elbow_z"]}, robot_model=MODEL, robot_hz=0,
                         effectors={"jab": "l_fist"})
    dec = Decoder()
    now = time.time_ns()

    def frame(i: int) -> None:
        pos = np.zeros(ares.DOF_COUNT)
        pos[ares.DOF_NAMES.index("l_elbow_z")] = -0.05 * i
        payload = encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=0.01 * i, seq=i, stream="copy"))
        logger.log(dec.decode("mocap/copy/joint_states", payload, now), now + i)

    for i in range(3):
        frame(i)
    for final in (False, True):
        p = Prediction(source="mocap", stream="copy", primitive="jab", seq=2, stamp=0.02, params=[0.5, 0.1, 1.4],
                       phase=0.2, residual_rad=0.01, dofs=["l_elbow_z"], times=[0.05, 0.1], positions=[[-0.25], [-0.5]],
                       start_time=0.0, duration_s=0.1, effector="l_fist", end_position=[0.3, 0.5, 1.3], movement=1,
                       final=final)
        assert logger.log(dec.decode("prediction/mocap/copy/jab", encode_message(p), now), now) is None
    before = logger.logged
    for i in range(3, 8):
        frame(i)
    track = logger._tracks[("mocap/copy", "jab")]
    assert len(track.points) >= 5 and np.linalg.norm(track.points[-1] - track.points[0]) > 0.01  # the fist moved
    assert logger.logged > before
    logger.flush(force=True)
    rec.flush()
    rec.disconnect()
    paths = entity_paths(rrd)
    assert {"/world/mocap/copy/prediction/jab", "/world/mocap/copy/prediction/jab/end",
            "/world/mocap/copy/observed/jab"} <= paths, paths


@pytest.mark.parametrize("bad", [{"rrd": None, "connect": None, "serve": False}])
def test_open_recording_needs_a_sink(bad):
    with pytest.raises(ValueError, match="no Rerun sink"):
        open_recording(**bad)
