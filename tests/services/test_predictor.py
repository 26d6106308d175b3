"""``ares predict`` and ``ares imitate`` over real Zenoh on loopback, with the real simulator,
controller, classifiers and replayer (multi-process): a recorded jab of the robot is replayed as a
second stream, predicted, and performed back by the robot.

One stack serves the module: router (in this process), simulator (real time, physics on),
controller (jab, hook, punch), classifiers of jab and hook (the same arm: both may follow the
movement) and of the human-fitted punch, predictor (jab, hook, the human punch), imitators of
``mocap/copy`` and ``mocap/punch``.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from shared import ares, keys
from shared.bus import client_config, open_router, open_session
from shared.codec import decode_joint_state, decode_message
from shared.control.lockstep import LockstepRobot
from shared.messages import ControllerEvent, ErrorReport, PerformRequest, Prediction
from shared.recording.joint_streams import write_joint_states
from shared.robot import Robot
from shared.primitive import PRIMITIVES_DIR
from tests.conftest import ServiceProcess, free_port, mocap_path, wait_for

TICK = 0.01
HUMAN_PUNCH = PRIMITIVES_DIR / "segments" / "punch.primitive.json"
PUNCH_CLIP = "bandai-namco-1/dataset-1_punch_normal_002.bvh"  # its first right punch: frames 44-51
TARGET = [0.57, 0.19, 1.52]  # a jab off the exemplars' depth (0.56): the controller refines it


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The robot's own jab, performed in lockstep (physics on), recorded as MCAP."""
    from services.controller.main import ControllerConfig, build_controller

    sim = LockstepRobot(build_controller(ControllerConfig(primitives=["jab", "hook"])))
    sim.run_until_idle()
    sim.run(0.3)
    reply = sim.submit(PerformRequest(primitive="jab", target=TARGET, duration_s=0.45, id="original"))
    assert reply.accepted, reply
    sim.run_until_idle()
    sim.run(0.3)
    finished = sim.event("finished", "original")
    end_q = sim.frames[int(round(finished.sim_time / TICK))]
    path = write_joint_states(tmp_path_factory.mktemp("rec") / "jab.mcap", sim.times, sim.frames)
    return path, Robot.load().site_position("l_fist", end_q), finished.sim_time - finished.start_time


class Stack:
    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = open_router(self.endpoint)
        connect = ["--connect", self.endpoint]
        self.procs = {
            "sim": ServiceProcess(["-m", "services.simulator", *connect]),
            "controller": ServiceProcess(["-m", "services.controller", *connect, "--primitives", "jab", "hook",
                                          "punch"]),
            # The paper model, as these bounds were measured with: the predictor starts fitting on the
            # classifier's "yes", and with the tracking model (later onsets, shorter yes-runs) the copy of the
            # jab ended 3.9 cm from the original against < 2 cm (to be re-measured by the prediction work).
            "jab": ServiceProcess(["-m", "services.classifier", "jab", "--model", "paper", *connect]),
            "hook": ServiceProcess(["-m", "services.classifier", "hook", "--model", "paper", *connect]),
            "punch": ServiceProcess(["-m", "services.classifier", str(HUMAN_PUNCH), "--model", "paper", *connect]),
            "predictor": ServiceProcess(["-m", "services.predictor", *connect, "--primitives", "jab", "hook",
                                         str(HUMAN_PUNCH), "--instance", "p1", "--stats-period-s", "0.5"]),
            "imitator": ServiceProcess(["-m", "services.imitator", *connect, "--stream", "mocap/copy",
                                        "--instance", "i1"]),
            "imitator2": ServiceProcess(["-m", "services.imitator", *connect, "--stream", "mocap/punch",
                                         "--instance", "i2"]),
        }
        self.session = open_session(client_config(self.endpoint))
        self.lock = threading.Lock()
        self.events: list[ControllerEvent] = []
        self.predictions: list[Prediction] = []
        self.errors: list[ErrorReport] = []
        self.states: dict[int, np.ndarray] = {}
        self.session.declare_subscriber(keys.events("ares"), self._append(self.events, ControllerEvent))
        self.session.declare_subscriber("prediction/mocap/*/*", self._append(self.predictions, Prediction))
        self.session.declare_subscriber("service/*/*/errors", self._append(self.errors, ErrorReport))
        self.session.declare_subscriber(keys.joint_states("ares"), self._on_state)

    def _append(self, target: list, cls):
        def callback(sample) -> None:
            with self.lock:
                target.append(decode_message(cls, sample.payload.to_bytes()))
        return callback

    def _on_state(self, sample) -> None:
        s = decode_joint_state(sample.payload.to_bytes())
        with self.lock:
            self.states[round(s.stamp / TICK)] = np.array(s.positions)

    def alive(self, name: str, instance: str) -> bool:
        replies = list(self.session.liveliness().get(keys.service_token(name, instance), timeout=1.0))
        return any(r.ok is not None for r in replies)

    def output(self) -> str:
        out = []
        for name, proc in self.procs.items():
            if proc.alive():
                proc.terminate()
            out.append(f"--- {name}\n{proc.output()[-3000:]}")
        return "\n".join(out)

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.alive():
                proc.terminate()
        self.session.close()
        self.router.close()


@pytest.fixture(scope="module")
def stack():
    s = Stack()
    try:
        ready = wait_for(lambda: all(s.alive(n, i) for n, i in (("predictor", "p1"), ("imitator", "i1"),
                                                                 ("imitator", "i2"), ("classifier", "jab"),
                                                                 ("classifier", "hook"), ("classifier", "punch"))),
                         timeout=90)
        assert ready, s.output()
        assert wait_for(lambda: any(e.kind == "posture_achieved" for e in s.events), timeout=30), s.output()
        yield s
    finally:
        s.close()


@pytest.mark.slow
def test_a_replayed_robot_jab_is_predicted_and_performed_back(stack, recording, tmp_path):
    path, original_end, original_duration = recording
    replay = ServiceProcess(["-m", "services.replayer", str(path), "--connect", stack.endpoint, "--stream", "copy",
                             "--stats-period-s", "0"])
    started = lambda: next((e for e in stack.events if e.kind == "started" and e.id.startswith("imitate")), None)  # noqa: E731
    assert wait_for(lambda: started() is not None, timeout=60), stack.output() + replay.output()
    assert replay.terminate() == 0
    event = started()
    assert event.primitive == "jab"  # the right primitive, though the hook's classifier may also have said yes
    assert wait_for(lambda: any(e.kind == "finished" and e.id == event.id for e in stack.events), timeout=15)
    with stack.lock:
        finished = next(e for e in stack.events if e.kind == "finished" and e.id == event.id)
        predictions = list(stack.predictions)
    # the predictor followed the movement and said where it would end, before it ended
    jab = [p for p in predictions if p.primitive == "jab" and p.stream == "copy"]
    finals = [p for p in jab if p.final]
    assert len(finals) == 1, [(p.primitive, p.final, p.stamp) for p in predictions[-5:]]
    halfway = [p for p in jab if 0.45 <= p.phase <= 0.55]
    assert halfway and np.linalg.norm(np.array(halfway[0].end_position) - original_end) < 0.03
    # the copy: same primitive, the fitted duration, ending where the original ended
    assert finished.duration_s == pytest.approx(finals[0].duration_s, abs=1e-6)
    assert finished.duration_s == pytest.approx(original_duration, abs=0.05)
    assert wait_for(lambda: round(finished.sim_time / TICK) in stack.states, timeout=5)
    copy_end = Robot.load().site_position("l_fist", stack.states[round(finished.sim_time / TICK)])
    assert np.linalg.norm(copy_end - original_end) < 0.02, (copy_end, original_end)


@pytest.mark.slow
def test_a_human_punch_is_performed_back_with_the_robots_punch(stack):
    """The replayed human punch (30 fps, as recorded) is recognized and predicted with the
    human-fitted punch and performed back by the robot's punch (models/primitives/punch.json),
    aimed where the human's fist ended; the robot cannot follow a 0.23 s punch to its end, so its
    fist ends a few centimetres short (measured here: the final prediction 0.6 cm from the human's
    fist end, the robot's fist 3.0 cm from it; in-process 4.5 cm median over the clip's five)."""
    from services.replayer.main import ReplayConfig, load_clip

    clip_path = mocap_path(PUNCH_CLIP)
    replay = ServiceProcess(["-m", "services.replayer", str(clip_path), "--connect", stack.endpoint, "--stream",
                             "punch", "--start", "30", "--end", "70", "--stats-period-s", "0"])
    started = lambda: next((e for e in stack.events if e.kind == "started" and e.id.startswith("imitate-mocap-punch")),  # noqa: E731
                           None)
    assert wait_for(lambda: started() is not None, timeout=60), stack.output() + replay.output()
    assert replay.terminate() == 0
    event = started()
    assert event.primitive == "punch"
    assert wait_for(lambda: any(e.kind == "finished" and e.id == event.id for e in stack.events), timeout=15)
    with stack.lock:
        finished = next(e for e in stack.events if e.kind == "finished" and e.id == event.id)
        final = next(p for p in stack.predictions if p.stream == "punch" and p.final)
    clip = load_clip(ReplayConfig(file=str(clip_path), start=30, end=70))
    human_end = Robot.load().site_position("r_fist", clip.q[list(clip.frames).index(51)])
    assert np.linalg.norm(np.array(final.end_position) - human_end) < 0.03  # where the human's fist ended
    assert np.linalg.norm(np.array(event.target) - human_end) < 0.03
    assert finished.duration_s == pytest.approx(final.duration_s, abs=0.03)  # 0.1 s clipped: the fitted one
    assert wait_for(lambda: round(finished.sim_time / TICK) in stack.states, timeout=5)
    robot_end = Robot.load().site_position("r_fist", stack.states[round(finished.sim_time / TICK)])
    assert np.linalg.norm(robot_end - human_end) < 0.08, (robot_end, human_end)


@pytest.mark.slow
def test_bad_input_is_reported_and_the_services_keep_running(stack):
    pub = stack.session.declare_publisher("mocap/bad/joint_states")
    pub.put(b"\x00garbage")
    stack.session.declare_publisher("recognition/mocap/bad").put(b'{"not": "a result"}')
    stack.session.declare_publisher("prediction/mocap/copy/jab").put(b"not json")

    def reported(service: str, code: str) -> bool:
        with stack.lock:
            return any(e.service == service and e.code == code for e in stack.errors)

    assert wait_for(lambda: reported("predictor", "decode"), timeout=10), stack.errors
    assert wait_for(lambda: reported("imitator", "decode"), timeout=10), stack.errors
    assert stack.procs["predictor"].alive() and stack.procs["imitator"].alive()


@pytest.mark.slow
def test_predictor_and_imitator_stop_cleanly_on_sigterm(stack):
    assert stack.procs["imitator2"].terminate() == 0
    assert stack.procs["imitator"].terminate() == 0
    assert stack.procs["predictor"].terminate() == 0
