"""The bus on hosts whose only interface is loopback (network namespaces, tests/netns.py): the
defaults work, everything listens on 127.0.0.1 only, a failure is said plainly and fast, and a
second host joins through the router."""

import json
import os
import sys

from shared.config import DEFAULT_ENDPOINT
from tests.conftest import REPO, wait_for

PY = sys.executable


def test_router_simulator_controller_and_perform_with_the_defaults(hosts, spawn):
    host = hosts.add()
    assert sorted(host.addresses()) == ["127.0.0.1/8", "::1/128"]  # a host with loopback only
    # No bus flags at all: the namespace has its own ports, so the defaults are what is tested.
    router = spawn("-m", "services.router", host=host)
    assert wait_for(lambda: "127.0.0.1:7447" in host.listening(), timeout=30), router.output()
    sim = spawn("-m", "services.simulator", host=host)
    controller = spawn("-m", "services.controller", host=host)

    perform = host.run(PY, "-m", "services.perform", "jab", "--wait", "--timeout-s", "60", cwd=REPO, timeout=90)
    assert perform.returncode == 0, perform.stdout + perform.stderr + sim.output() + controller.output()
    reply, end = (json.loads(line) for line in perform.stdout.strip().splitlines())
    assert reply["accepted"] and end["kind"] == "finished" and end["id"] == reply["id"]

    listening = host.listening()
    assert len(listening) >= 3, listening  # the router and one port per service
    assert all(address.startswith("127.0.0.1:") for address in listening), listening
    for proc in (controller, sim, router):
        assert proc.terminate() == 0, proc.output()


def test_the_demo_stack_carries_data_between_its_processes(hosts, tmp_path):
    """The demo's path: its router and session in one process (Stack), a service in another."""
    host = hosts.add()
    run = host.run(PY, "-m", "tests.services.echo_check", "stack", DEFAULT_ENDPOINT, str(tmp_path / "logs"),
                   cwd=REPO, timeout=90)
    assert run.returncode == 0, run.stdout + run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["echoed"] and result["exit_codes"] == {"echo/e1": 0}


def test_demo_says_plainly_and_at_once_when_peers_cannot_meet(hosts, tmp_path):
    """Listening on zenoh's default (all interfaces) is the original fault: a peer on a loopback-only
    host then advertises no address. The demo must say so within seconds, not time out after 180 s."""
    host = hosts.add()
    env = {**os.environ, "ARES_LISTEN": "tcp/[::]:0"}  # every member and the demo's own sessions
    run = host.run(PY, "-m", "services.demo", "--out", str(tmp_path / "demo"), "--mocap", "", cwd=REPO, env=env,
                   timeout=90)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "did not reach each other" in run.stderr and "tcp/[::]:0" in run.stderr, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    assert not list((tmp_path / "demo").glob("logs/*.log"))  # it stopped before starting any service


def test_a_second_host_joins_through_the_router_in_client_mode(hosts, spawn):
    a, b = hosts.add(), hosts.add()
    hosts.link(a, "10.77.0.1/24", b, "10.77.0.2/24")
    router = spawn("-m", "services.router", "--listen", "tcp/0.0.0.0:7447", host=a)
    echo = spawn("-m", "tests.services.echo_service", "--instance", "a1", host=a)  # the defaults: peer on loopback
    assert wait_for(lambda: len(a.listening()) >= 2, timeout=30), router.output() + echo.output()

    client = b.run(PY, "-m", "tests.services.echo_check", "client", "--mode", "client",
                   "--connect", "tcp/10.77.0.1:7447", "--timeout-s", "30", cwd=REPO, timeout=60)
    assert client.returncode == 0, client.stdout + client.stderr + echo.output()
    assert json.loads(client.stdout)["reached"][0].startswith("router ")

    # A peer with the defaults cannot join from another host (the router does not forward between
    # peers, and theirs listen on their own loopback): it gets nothing, and says so when it starts.
    peer = b.run(PY, "-m", "tests.services.echo_check", "client", "--connect", "tcp/10.77.0.1:7447",
                 "--timeout-s", "3", cwd=REPO, timeout=60)
    assert peer.returncode == 1, peer.stdout + peer.stderr
    assert "listening on loopback only" in peer.stderr and "--mode client" in peer.stderr, peer.stderr
    assert echo.terminate() == 0 and router.terminate() == 0
