"""shared.service over a real Zenoh router with a real service subprocess."""

import socket
import threading

import zenoh

from shared import keys
from shared.codec import decode_message
from shared.messages import ErrorReport, ServiceStats
from tests.conftest import wait_for


def test_service_lifecycle_token_errors_stats_and_sigterm(bus, router, spawn):
    echoed, errors, stats, alive = [], [], [], set()
    lock = threading.Lock()
    bus.declare_subscriber("test/echo/out", lambda s: echoed.append(s.payload.to_bytes()))
    bus.declare_subscriber("service/echo/t1/errors", lambda s: errors.append(decode_message(ErrorReport, s.payload.to_bytes())))
    bus.declare_subscriber(keys.service_stats("echo", "t1"), lambda s: stats.append(decode_message(ServiceStats, s.payload.to_bytes())))

    def on_token(sample):
        with lock:
            (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(str(sample.key_expr))

    bus.liveliness().declare_subscriber("service/**", on_token, history=True)
    proc = spawn("-m", "tests.services.echo_service", "--connect", router, "--instance", "t1", "--stats-period-s", "0.2")
    assert wait_for(lambda: "service/echo/t1" in alive, timeout=20), proc.output()
    pub = bus.declare_publisher("test/echo/in")
    assert wait_for(lambda: (pub.put(b"hi"), bool(echoed))[1], timeout=5)
    assert echoed[0] == b"HI"
    pub.put(b"\xff\xfe")
    assert wait_for(lambda: bool(errors), timeout=5)
    assert errors[0].code == "decode" and "not UTF-8" in errors[0].detail and errors[0].key == "test/echo/in"
    pub.put(b"still alive")
    assert wait_for(lambda: b"STILL ALIVE" in echoed, timeout=5)
    assert wait_for(lambda: any(s.counters.get("error.decode") == 1 for s in stats), timeout=5)
    assert proc.terminate() == 0
    assert wait_for(lambda: "service/echo/t1" not in alive, timeout=10)


def test_router_process_stops_cleanly(spawn, endpoint):
    proc = spawn("-m", "services.router", "--listen", endpoint)
    host, port = endpoint.removeprefix("tcp/").split(":")

    def listening() -> bool:
        try:
            socket.create_connection((host, int(port)), timeout=0.2).close()
            return True
        except OSError:
            return False

    assert wait_for(listening, timeout=20)
    assert proc.alive()
    assert proc.terminate() == 0
