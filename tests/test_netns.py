"""tests/netns.py: namespaces are real hosts with loopback only, and they go away whatever happens."""

import subprocess

import pytest

from tests.netns import PREFIX, Host, Hosts, unavailable

pytestmark = pytest.mark.skipif(unavailable() is not None, reason=str(unavailable()))


def namespaces() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


def test_hosts_and_what_runs_in_them_are_gone_after_a_failing_test():
    with pytest.raises(RuntimeError, match="the test failed"):
        with Hosts() as hosts:
            a, b = hosts.add(), hosts.add()
            hosts.link(a, "10.78.0.1/24", b, "10.78.0.2/24")
            assert sorted(a.addresses())[:3] == ["10.78.0.1/24", "127.0.0.1/8", "::1/128"]  # + the veth's fe80::
            assert "10.78.0.2/24" in b.addresses()
            sleeper = a.popen("sleep", "600")
            raise RuntimeError("the test failed")
    assert sleeper.wait(timeout=10) != 0  # killed, not left running
    assert not {a.name, b.name} & namespaces()


def test_a_namespace_left_by_a_killed_run_is_removed_by_the_next():
    stale = Host(f"{PREFIX}4194305-0")  # above the kernel's pid limit: its creator cannot be alive
    subprocess.run(["ip", "netns", "add", stale.name], check=True)
    try:
        with Hosts() as hosts:
            assert stale.name not in namespaces()
            assert hosts.add().addresses() == ["127.0.0.1/8", "::1/128"]
    finally:
        subprocess.run(["ip", "netns", "delete", stale.name], capture_output=True)
