"""deploy/zenoh-router.json5 with real sessions: users and passwords, and the access-control list.

Finding 1 of issue 13: a peer on another host had a jab accepted, spoofed the simulator's
liveliness token and moved l_shoulder_x by 2.69 rad with its own joint commands. Here a router
runs the deployment's config (as a process, `ares router --zenoh-config ... --users ...`), the
simulator and the controller join it as clients with their own credentials, and sessions of the
other users (and of nobody) try what the red team did.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from shared.control.client import perform
from shared import ares, keys
from shared.bus import BusError, open_session
from shared.codec import JointCommand, decode_joint_state, decode_message, encode_joint_command
from shared.config import BusConfig
from shared.credentials import make_credentials
from shared.messages import ControllerEvent, ErrorReport, PerformRequest
from tests.conftest import REPO, free_port, wait_for

ROUTER_CONFIG = REPO / "deploy" / "zenoh-router.json5"


def out_of_limits_command() -> bytes:
    """A command the simulator rejects (and reports) if it ever reaches it: proof of arrival."""
    return encode_joint_command(JointCommand(("l_shoulder_x",), np.array([9.0])))


class Probe:
    """A client session of one user, recording events, the simulator's error reports and states."""

    def __init__(self, endpoint: str, credentials) -> None:
        self.session = open_session(BusConfig(mode="client", connect=[endpoint],
                                              credentials=None if credentials is None else str(credentials)))
        self.lock = threading.Lock()
        self.events: list[ControllerEvent] = []
        self.errors: list[ErrorReport] = []
        self.states = 0
        self.session.declare_subscriber(keys.events("ares"), self._on_event)
        self.session.declare_subscriber("robot/ares/errors", self._on_error)
        self.session.declare_subscriber(keys.joint_states("ares"), self._on_state)

    def _on_event(self, sample) -> None:
        with self.lock:
            self.events.append(decode_message(ControllerEvent, sample.payload.to_bytes()))

    def _on_error(self, sample) -> None:
        with self.lock:
            self.errors.append(decode_message(ErrorReport, sample.payload.to_bytes()))

    def _on_state(self, sample) -> None:
        decode_joint_state(sample.payload.to_bytes())
        with self.lock:
            self.states += 1

    def tokens(self, pattern: str) -> set[str]:
        return {str(r.ok.key_expr) for r in self.session.liveliness().get(pattern, timeout=2.0) if r.ok is not None}

    def out_of_limits_reports(self) -> int:
        with self.lock:
            return sum(e.count for e in self.errors if e.code == "out_of_limits")


@pytest.mark.slow
def test_only_the_right_users_perform_or_command_the_robot(tmp_path, spawn):
    files = make_credentials(tmp_path / "secrets")
    wrong = tmp_path / "wrong.cred"
    wrong.write_text("operator:not-the-password\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("-m", "services.router", "--zenoh-config", str(ROUTER_CONFIG), "--listen", endpoint,
                   "--users", str(files["dictionary"]))

    def as_client(role: str) -> list[str]:
        return ["--mode", "client", "--connect", endpoint, "--credentials", str(files[role])]

    sim = spawn("-m", "services.simulator", *as_client("simulator"), "--instance", "s1")
    # the controller finds its file by its role in the set's folder (ARES_CREDENTIALS_DIR, as in compose.yaml)
    ctl = spawn("-m", "services.controller", "--mode", "client", "--connect", endpoint, "--instance", "c1",
                env={"ARES_CREDENTIALS_DIR": str(tmp_path / "secrets")})
    operator = None
    deadline = time.monotonic() + 30
    while operator is None:  # the router process may still be starting
        try:
            operator = Probe(endpoint, files["operator"])
        except BusError:
            assert time.monotonic() < deadline and router.alive(), router.output()
            time.sleep(0.2)
    assert wait_for(lambda: operator.tokens("service/*/*") >= {"service/simulator/s1", "service/controller/c1"}, 60), (
        sim.output() if not sim.alive() else "", ctl.output() if not ctl.alive() else "")

    # nobody, and a wrong password: the router refuses the session itself
    for credentials in (None, wrong):
        with pytest.raises(BusError, match="refuse"):
            open_session(BusConfig(mode="client", connect=[endpoint],
                                   credentials=None if credentials is None else str(credentials)))

    # a user who may read but not command: sees the robot, its perform gets no answer, its joint
    # commands and its forged liveliness token never reach anyone
    observer = Probe(endpoint, files["observer"])
    assert wait_for(lambda: observer.states > 20, 10)  # reading is allowed
    assert perform(observer.session, "ares", PerformRequest(primitive="jab"), timeout_s=2.0) is None
    forged = observer.session.liveliness().declare_token("service/simulator/forged")
    pub = observer.session.declare_publisher(keys.joint_commands("ares"))
    for _ in range(20):
        pub.put(out_of_limits_command())
    time.sleep(1.5)
    assert operator.out_of_limits_reports() == 0
    assert "service/simulator/forged" not in operator.tokens("service/simulator/*")
    forged.undeclare()

    # the same command under the controller's credentials does reach the simulator (and is rejected
    # by it): so the silence above is the access-control list, not a test that cannot see
    as_controller = Probe(endpoint, files["controller"])
    as_controller.session.declare_publisher(keys.joint_commands("ares")).put(out_of_limits_command())
    assert wait_for(lambda: operator.out_of_limits_reports() == 1, 10)

    # the operator performs, and the movement finishes
    reply = perform(operator.session, "ares", PerformRequest(primitive="jab", id="op-1"), timeout_s=10.0)
    assert reply is not None and reply.accepted, reply
    assert wait_for(lambda: any(e.kind == "finished" and e.id == "op-1" for e in operator.events), 15)
    with operator.lock:
        started = [e.id for e in operator.events if e.kind == "started"]
    assert started == ["op-1"]  # nothing the observer sent was ever started

    # replicas of a classifier (classify --group) find each other by liveliness tokens under group/**:
    # the classifier user may declare them, the observer may not
    as_classifier = Probe(endpoint, files["classifier"])
    replica = as_classifier.session.liveliness().declare_token("group/jab/replica-1")
    forged_replica = observer.session.liveliness().declare_token("group/jab/forged")
    assert wait_for(lambda: "group/jab/replica-1" in operator.tokens("group/jab/*"), 10)
    assert "group/jab/forged" not in operator.tokens("group/jab/*")
    replica.undeclare()
    forged_replica.undeclare()
    assert sim.alive() and ctl.alive() and router.alive()
    for probe in (operator, observer, as_controller, as_classifier):
        probe.session.close()
    assert ctl.terminate() == 0 and sim.terminate() == 0 and router.terminate() == 0


def test_no_program_takes_a_password_on_its_command_line():
    """Credentials come from a file or the environment: no flag shows a password in ps."""
    from services.cli import COMMANDS
    import importlib
    import dataclasses

    from shared.config import build_parser

    for name, (entry, _) in COMMANDS.items():
        module = importlib.import_module(entry.split(":")[0])
        for obj in vars(module).values():
            if (dataclasses.is_dataclass(obj) and isinstance(obj, type) and obj.__name__.endswith("Config")
                    and obj.__module__.startswith("services.")):
                flags = [o for a in build_parser(obj)._actions for o in a.option_strings]
                assert not [f for f in flags if "password" in f or "secret" in f], (name, obj, flags)


def test_the_tls_router_config_has_the_same_rules_as_the_password_one():
    import json

    import zenoh

    plain = json.loads(zenoh.Config.from_file(str(ROUTER_CONFIG)).get_json("access_control"))
    tls = json.loads(zenoh.Config.from_file(str(ROUTER_CONFIG.with_name("zenoh-router-tls.json5"))).get_json("access_control"))
    assert plain["rules"] == tls["rules"] and plain["policies"] == tls["policies"]
    assert [(s["id"], s["usernames"]) for s in plain["subjects"]] == [(s["id"], s["cert_common_names"]) for s in tls["subjects"]]
    from shared.credentials import ROLES

    assert {s["id"] for s in plain["subjects"]} == set(ROLES)


@pytest.mark.slow
def test_tls_with_client_certificates_identifies_each_program(tmp_path, spawn):
    """The stronger option: mutual TLS, subjects by certificate CN (deploy/make-certs)."""
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: deploy/make-certs needs it")
    certs = tmp_path / "deploy" / "secrets" / "tls"
    subprocess.run([str(REPO / "deploy" / "make-certs"), str(certs)], check=True, capture_output=True)
    endpoint = f"tls/localhost:{free_port()}"
    # the config names its certificates relative to the router's working directory
    router = spawn("-m", "services.router", "--zenoh-config", str(ROUTER_CONFIG.with_name("zenoh-router-tls.json5")),
                   "--listen", endpoint, cwd=tmp_path)

    def session(role: str | None):
        config = None if role is None else str(certs / f"{role}.json5")
        return open_session(BusConfig(mode="client", connect=[endpoint], zenoh_config=config))

    deadline = time.monotonic() + 30
    while True:
        try:
            observer = session("observer")
            break
        except BusError:
            assert time.monotonic() < deadline and router.alive(), router.output()
            time.sleep(0.2)
    heard: list[bytes] = []
    listener = session("simulator")  # another program: a session hears its own puts without the router
    listener.declare_subscriber(keys.joint_commands("ares"), lambda s: heard.append(s.payload.to_bytes()))
    controller = session("controller")
    time.sleep(0.5)
    controller.put(keys.joint_commands("ares"), b"from the controller")
    observer.put(keys.joint_commands("ares"), b"from the observer")
    assert wait_for(lambda: b"from the controller" in heard, 5)
    time.sleep(0.5)
    assert heard == [b"from the controller"]
    with pytest.raises(BusError):  # no client certificate: no session
        open_session(BusConfig(mode="client", connect=[endpoint],
                               zenoh_config=str(_ca_only(certs, tmp_path))))
    for s in (controller, observer, listener):
        s.close()
    assert router.terminate() == 0


def _ca_only(certs, tmp_path):
    """A client config that trusts the CA but presents no certificate of its own."""
    path = tmp_path / "no-cert.json5"
    path.write_text('{ transport: { link: { tls: { root_ca_certificate: "%s" } } } }' % (certs / "ca.pem"))
    return path
