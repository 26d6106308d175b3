"""shared.bus: where sessions listen by default, and what a program says when it hears nobody
(real Zenoh sessions on loopback; the loopback-only host itself is tests/services/test_loopback_host.py)."""

import json
import os
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import psutil
import pytest

from shared.bus import BusError, check_peers_meet, client_config, loopback_peer_to_remote, open_router, open_session, zenoh_config
from shared.config import DEFAULT_ENDPOINT, BusConfig, ServiceConfig, load_config
from tests.conftest import REPO, free_port, wait_for


def listen_of(cfg: BusConfig) -> list[str]:
    return json.loads(zenoh_config(cfg).get_json("listen/endpoints"))


def test_everything_listens_on_loopback_unless_told_otherwise(tmp_path):
    assert listen_of(load_config(ServiceConfig, [], env={})) == ["tcp/127.0.0.1:0"]
    assert listen_of(load_config(ServiceConfig, ["--mode", "router"], env={})) == [DEFAULT_ENDPOINT]
    assert listen_of(load_config(ServiceConfig, ["--mode", "client"], env={})) == []
    assert listen_of(load_config(ServiceConfig, ["--listen"], env={})) == []  # a peer that listens nowhere
    assert listen_of(load_config(ServiceConfig, [], env={"ARES_LISTEN": "tcp/0.0.0.0:7000"})) == ["tcp/0.0.0.0:7000"]
    # A --zenoh-config file's listen endpoints win over the default, not over --listen.
    file = tmp_path / "z.json5"
    file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7555"] } }')
    assert listen_of(BusConfig(zenoh_config=str(file))) == ["tcp/127.0.0.1:7555"]
    assert listen_of(BusConfig(zenoh_config=str(file), listen=["tcp/127.0.0.1:7556"])) == ["tcp/127.0.0.1:7556"]
    (tmp_path / "mode.json5").write_text('{ mode: "peer" }')
    assert listen_of(BusConfig(zenoh_config=str(tmp_path / "mode.json5"))) == ["tcp/127.0.0.1:0"]


def _listening(proc: psutil.Process) -> set[tuple[str, int]]:
    return {(c.laddr.ip, c.laddr.port) for c in proc.net_connections("tcp") if c.status == psutil.CONN_LISTEN}


def test_a_default_session_opens_no_socket_beyond_loopback(router):
    me = psutil.Process()
    before = _listening(me)
    session = open_session(client_config(router))
    try:
        opened = _listening(me) - before
    finally:
        session.close()
    assert opened and all(ip == "127.0.0.1" for ip, _ in opened), opened


def test_two_default_peers_meet_through_a_router_and_the_check_says_when_they_cannot(router):
    check_peers_meet(client_config(router), timeout_s=10)
    nobody = f"tcp/127.0.0.1:{free_port()}"  # no router there
    with pytest.raises(BusError, match=r"no Zenoh peer or router reachable for 1 s at tcp/127\.0\.0\.1:\d+: start `ares router`"):
        check_peers_meet(client_config(nobody), timeout_s=1)


def test_a_peer_on_loopback_that_connects_to_another_host_is_told_why_it_will_hear_nothing():
    far = ["tcp/203.0.113.7:7447"]  # TEST-NET-3: never this host's address
    warning = loopback_peer_to_remote(BusConfig(connect=far))
    assert warning and "tcp/203.0.113.7:7447" in warning and "--mode client" in warning
    assert loopback_peer_to_remote(BusConfig(connect=far, mode="client")) is None
    assert loopback_peer_to_remote(BusConfig(connect=far, listen=["tcp/203.0.113.8:0"])) is None
    assert loopback_peer_to_remote(BusConfig()) is None
    assert loopback_peer_to_remote(BusConfig(connect=["tcp/localhost:7447", "tcp/[::1]:7447"])) is None


class EchoService:
    """tests/services/echo_service.py as a process whose log is read while it runs."""

    def __init__(self, log: Path, *args: str) -> None:
        self.log = log
        with log.open("w") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "tests.services.echo_service", *args], cwd=REPO,
                                         stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def text(self) -> str:
        return self.log.read_text()

    def says(self, text: str, timeout: float = 30) -> bool:
        return wait_for(lambda: text in self.text(), timeout=timeout)

    def stop(self) -> int:
        self.proc.terminate()
        try:
            return self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise


def test_a_service_warns_when_it_hears_nobody_and_says_when_it_does(endpoint, tmp_path: Path):
    echo = EchoService(tmp_path / "echo.log", "--connect", endpoint, "--instance", "w1", "--warn-no-peer-s", "1")
    with ExitStack() as later:
        later.callback(echo.stop)
        assert echo.says(f"no Zenoh peer or router reachable for 1 s at {endpoint}: start `ares router`"), echo.text()
        later.callback(open_router(endpoint).close)  # now it reaches a router, but a router carries no data to it
        assert echo.says("no Zenoh peer reached for 1 s, only router "), echo.text()
        assert "either no other service runs" in echo.text()
        later.callback(open_session(client_config(endpoint)).close)
        assert echo.says("bus: reached "), echo.text()
        assert echo.text().count("WARNING") == 2, echo.text()  # once per way of being cut off, not once per poll
    assert echo.proc.returncode == 0, echo.text()


def test_a_client_mode_service_waits_for_its_router_and_says_so(endpoint, tmp_path: Path):
    echo = EchoService(tmp_path / "echo.log", "--mode", "client", "--connect", endpoint, "--instance", "c1",
                       "--warn-no-peer-s", "1")
    with ExitStack() as later:
        later.callback(echo.stop)
        assert echo.says(f"no Zenoh peer or router reachable for 1 s at {endpoint}"), echo.text()
        assert echo.proc.poll() is None  # still trying, not dead
        later.callback(open_router(endpoint).close)
        session = open_session(client_config(endpoint))
        later.callback(session.close)
        assert wait_for(lambda: any(r.ok for r in session.liveliness().get("service/echo/c1", timeout=0.5)), timeout=30), \
            echo.text()
        assert "Traceback" not in echo.text()
    assert echo.proc.returncode == 0, echo.text()


def test_perform_says_plainly_why_nobody_answered(endpoint):
    def perform(*flags: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "services.perform", "jab", "--connect", endpoint, "--timeout-s", "1",
                               *flags], cwd=REPO, capture_output=True, text=True, timeout=60)

    run = perform("--mode", "client")  # a client cannot even open a session without its router
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert run.stderr.startswith(f"ares perform: no Zenoh peer or router reachable at {endpoint}"), run.stderr

    run = perform()
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert run.stderr.startswith(f"ares perform: no reply on robot/ares/perform within 1 s: no Zenoh peer or router "
                                 f"reachable at {endpoint}: start `ares router` (or `ares demo`)"), run.stderr
    assert json.loads(run.stdout)["error"] == "no reply on robot/ares/perform within 1 s"

    router = open_router(endpoint)  # reachable now, but no controller (no peer at all) behind it
    try:
        run = perform()
    finally:
        router.close()
    assert run.returncode == 2, run.stdout + run.stderr
    assert "no Zenoh peer reached, only router " in json.loads(run.stdout)["reason"], run.stdout


def test_samples_carry_their_publish_time_and_what_their_payload_is(router):
    """Every session stamps what it publishes (the recorder's log time) and publishers name their
    payload's encoding, so a generic Zenoh tool can tell JSON from a binary joint frame."""
    import time

    import zenoh

    from shared.bus import sample_time_ns
    from shared.codec import JOINT_FRAME_ENCODING, json_encoding
    from shared.messages import ControllerEvent

    got = []
    with ExitStack() as stack:
        sub_session = stack.enter_context(open_session(client_config(router)))
        pub_session = stack.enter_context(open_session(client_config(router)))
        sub_session.declare_subscriber("t/**", lambda s: got.append((s, time.time_ns())))
        frames = pub_session.declare_publisher("t/frames", encoding=JOINT_FRAME_ENCODING)
        events = pub_session.declare_publisher("t/events", encoding=json_encoding(ControllerEvent))
        assert wait_for(lambda: frames.matching_status.matching and events.matching_status.matching, 10)
        before = time.time_ns()
        frames.put(b"AJ")
        events.put(b"{}")
        assert wait_for(lambda: len(got) == 2, 10)
    by_key = {str(s.key_expr): (s, received) for s, received in got}
    assert str(by_key["t/frames"][0].encoding) == "application/vnd.ares.joint-frame"
    assert str(by_key["t/events"][0].encoding) == "application/json;ControllerEvent"
    for sample, received in by_key.values():
        assert sample.timestamp is not None
        assert before - 1e8 <= sample_time_ns(sample, 0) <= received  # the publisher's clock, at put
    assert sample_time_ns(type("Unstamped", (), {"timestamp": None})(), 42) == 42


def test_a_message_over_the_limit_is_dropped_between_processes_of_one_host(router):
    """The transport's size limit holds on loopback too: Zenoh's implicit shared-memory transport,
    which carried same-host messages over 3 KB past it, is off (a 10 MB request was delivered or
    not depending on its pool's state)."""
    from shared import limits

    sizes = []
    with ExitStack() as stack:
        sub_session = stack.enter_context(open_session(client_config(router)))
        pub_session = stack.enter_context(open_session(client_config(router)))
        sub_session.declare_subscriber("t/big", lambda s: sizes.append(len(s.payload.to_bytes())))
        publisher = pub_session.declare_publisher("t/big")
        assert wait_for(lambda: publisher.matching_status.matching, 10)
        for size in (limits.MAX_MESSAGE_BYTES + 1, 10 << 20, 64 << 10, limits.MAX_MESSAGE_BYTES // 2):
            publisher.put(b"x" * size)
        assert wait_for(lambda: len(sizes) >= 2, 10), sizes
        time.sleep(0.5)  # room for anything that came late
    assert sizes == [64 << 10, limits.MAX_MESSAGE_BYTES // 2]
