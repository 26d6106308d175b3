"""Opening Zenoh sessions the same way in every program (flags as in zenoh-python's examples), and
saying so plainly when a session reaches nobody.

Defaults (docs/bus.md): peer mode, multicast scouting off, connect to ``tcp/127.0.0.1:7447`` where
``ares router`` or ``ares demo`` listens, and listen on loopback only (a free port on 127.0.0.1; a
router on ``tcp/127.0.0.1:7447``). A peer keeps retrying its connect endpoints in the background,
so start order does not matter.

Why a peer listens on 127.0.0.1 and not on zenoh's default ``tcp/[::]:0``: a listener on an
unspecified address advertises the host's *non-loopback* addresses only, so on a host whose only
interface is loopback (a container without a network, a network namespace) a peer advertises no
locator at all. Peers meet through the router's gossip, which hands each one the others' advertised
locators, and since Zenoh 1.9 a router never forwards data between two peers (it expects them to
connect to each other). With nothing advertised they never do: each reaches the router and no data
passes. A peer listening on 127.0.0.1 advertises ``tcp/127.0.0.1:<port>``, which every process on
the host can reach, and nothing on another interface can.

Usage::

    session = open_session(cfg)                  # cfg: any BusConfig
    router = open_router("tcp/127.0.0.1:7447")   # e.g. in tests
    watch = ReachabilityWatch(session, cfg, log).start()   # warns when it reaches nobody
"""

from __future__ import annotations

import ipaddress
import json
import logging
import socket
import threading
import time
import uuid

import psutil
import zenoh

from shared import keys, limits
from shared.config import NO_PEER_WARNING_S, BusConfig
from shared.credentials import program_credentials

log = logging.getLogger(__name__)
_logging_initialised = False


class BusError(RuntimeError):
    """The bus does not carry data between the programs of this system (the message says why)."""


def zenoh_config(bus: BusConfig, *, dictionary_file: str | None = None) -> zenoh.Config:
    """The Zenoh config of ``bus``: its file, then the flags; this program's credentials (from a
    file or the environment, shared.credentials); and, for a router, ``dictionary_file``: the
    users it authenticates."""
    conf = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    if bus.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    # --listen wins over the file; our loopback default does not, so a deployment's file can say
    # where its router listens (e.g. TLS endpoints) without repeating it on the command line.
    if bus.listen is not None or not _sets(conf, "listen/endpoints"):
        conf.insert_json5("listen/endpoints", json.dumps(bus.listen_endpoints()))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(bus.multicast_scouting)))
    # Every sample carries its publisher's time (a hybrid logical clock): the recorder's log time,
    # right even for samples it takes from a backlog (docs/recorder.md).
    conf.insert_json5("timestamping/enabled", "true")
    # Zenoh reassembles messages up to 1 GiB by default; nothing here is larger than a few MB, so a
    # bigger one is dropped by the transport before any service copies it (the link stays up).
    if not _sets(conf, "transport/link/rx/max_message_size"):
        conf.insert_json5("transport/link/rx/max_message_size", json.dumps(limits.MAX_MESSAGE_BYTES))
    # Zenoh (>= 1.1) implicitly moves every put, query and reply over 3 KB between processes of one
    # host through a 16 MB shared-memory pool, where that limit does not apply: a 10 MB message
    # got through or was dropped depending on the pool's state. Our frames are ~1 KB, so nothing
    # hot used it; off, the limit holds on every link (a deployment's file may turn it back on).
    if not _sets(conf, "transport/shared_memory/transport_optimization/enabled"):
        conf.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
    user, password = program_credentials(bus.credentials)
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if dictionary_file is not None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary_file)))
    return conf


def _sets(conf: zenoh.Config, key: str) -> bool:
    """Whether a config file changed ``key`` from Zenoh's default."""
    return conf.get_json(key) != zenoh.Config().get_json(key)


def sample_time_ns(sample: zenoh.Sample, fallback_ns: int) -> int:
    """When a sample was published, ns since the Unix epoch: its Zenoh timestamp (the publisher's
    hybrid logical clock), else ``fallback_ns``."""
    stamp = sample.timestamp
    return fallback_ns if stamp is None else stamp.get_time_as_ntp64().as_nanos()


def open_session(bus: BusConfig, *, dictionary_file: str | None = None) -> zenoh.Session:
    global _logging_initialised
    if not _logging_initialised:
        zenoh.init_log_from_env_or("error")
        _logging_initialised = True
    conf = zenoh_config(bus, dictionary_file=dictionary_file)
    if (warning := loopback_peer_to_remote(bus)) is not None:
        log.warning(warning)
    log.debug("opening Zenoh session mode=%s connect=%s listen=%s", bus.mode, bus.connect,
              conf.get_json("listen/endpoints"))
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        # A client (unlike a peer) cannot open without a router: say so as a BusError, not a traceback.
        if bus.mode == "client" and "Unable to connect" in str(exc):
            raise BusError(f"{unreachable_hint(bus)} (a client needs its router up to open a session; "
                           f"{_auth_hint(bus)})") from None
        raise


def _auth_hint(bus: BusConfig) -> str:
    user, _ = program_credentials(bus.credentials)
    if user is None:
        return "a router that requires authentication refuses a client without credentials: --credentials FILE"
    return f"or the router refused user {user!r}: check its password and the router's user dictionary"


def open_router(*listen: str) -> zenoh.Session:
    """A Zenoh router inside this process, listening on the given endpoints (no connects)."""
    return open_session(BusConfig(mode="router", connect=[], listen=list(listen)))


def client_config(endpoint: str) -> BusConfig:
    """Bus settings for a program that joins the system at ``endpoint``: a peer with the services'
    defaults (listening on loopback), so it exchanges data with them directly."""
    return BusConfig(connect=[endpoint])


def _host(endpoint: str) -> str:
    """``tcp/10.0.0.1:7447#iface=eth0`` -> ``10.0.0.1``; ``tcp/[::1]:7447`` -> ``::1``."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    return address.rsplit(":", 1)[0].strip("[]")


def _is_loopback(host: str) -> bool | None:
    """True/False for an IP literal or ``localhost``; None for a name (not resolved: no DNS here)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return None


def _is_other_host(host: str) -> bool:
    """Whether ``host`` is an IP literal that is neither loopback nor one of this host's addresses."""
    if _is_loopback(host) is not False:
        return False
    ip = ipaddress.ip_address(host)
    own = {ipaddress.ip_address(a.address.split("%")[0]) for addrs in psutil.net_if_addrs().values()
           for a in addrs if a.family in (socket.AF_INET, socket.AF_INET6)}
    return ip not in own


def loopback_peer_to_remote(bus: BusConfig) -> str | None:
    """A warning when a peer listening on loopback only connects to another host: the router there
    will not forward between it and that host's peers, and they cannot reach its 127.0.0.1."""
    if bus.mode != "peer" or bus.zenoh_config:
        return None
    listen = bus.listen_endpoints()
    remote = [ep for ep in bus.connect if _is_other_host(_host(ep))]
    if not remote or not all(_is_loopback(_host(ep)) for ep in listen):
        return None
    return (f"peer connecting to {', '.join(remote)} on another host while listening on loopback only "
            f"({', '.join(listen) or 'nowhere'}): peers there cannot reach this one and the router will "
            "not forward between peers; use --mode client (everything through that router), a router on "
            "this host connected to it, or --listen tcp/<this host's address>:0 (docs/bus.md)")


# ------------------------------------------------------------------ reachability
def reached(session: zenoh.Session) -> list[str]:
    """The Zenoh nodes this session has a transport to, e.g. ``["router 1a2b3c4d", "peer 5e6f7a8b"]``."""
    return [f"{str(t.whatami).lower()} {str(t.zid)[:8]}" for t in session.info.transports()]


def unreachable_hint(bus: BusConfig, for_s: float | None = None) -> str:
    """What to tell a user whose session reaches no Zenoh peer or router."""
    where = f"at {', '.join(bus.connect)}" if bus.connect else "(no --connect endpoint)"
    return (f"no Zenoh peer or router reachable{_for(for_s)} {where}: start `ares router` (or `ares demo`), "
            "or pass --connect <endpoint>")


def isolation(session: zenoh.Session, bus: BusConfig, for_s: float | None = None) -> str | None:
    """Why this session hears none of the system's services, if its transports say so: it reached
    nothing, or (a peer) only routers, which never forward data between peers. None when it reached
    a peer, or a router in client mode."""
    return _isolation(reached(session), bus, for_s)


def _isolation(nodes: list[str], bus: BusConfig, for_s: float | None) -> str | None:
    if not nodes:
        return unreachable_hint(bus, for_s)
    if bus.mode == "peer" and all(n.startswith("router ") for n in nodes):
        return (f"no Zenoh peer reached{_for(for_s)}, only {', '.join(nodes)}: either no other service runs, or "
                f"they cannot reach this one ({_peers_must_meet(bus)})")
    return None


def _for(seconds: float | None) -> str:
    return f" for {seconds:g} s" if seconds else ""


def _peers_must_meet(bus: BusConfig) -> str:
    return ("a router does not forward data between peers: they must connect to each other's listen "
            f"endpoints, here {', '.join(bus.listen_endpoints()) or 'none'}; see docs/bus.md")


class ReachabilityWatch:
    """Logs a warning when ``session`` has been cut off (:func:`isolation`) for ``after_s`` seconds,
    and an info line when it reaches a peer again. A daemon thread reads zenoh's session info."""

    def __init__(self, session: zenoh.Session, bus: BusConfig, logger: logging.Logger,
                 after_s: float = NO_PEER_WARNING_S, poll_s: float = 0.25) -> None:
        self.session, self.bus, self.log = session, bus, logger
        self.after_s, self.poll_s = after_s, poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-reachability", daemon=True)

    def start(self) -> ReachabilityWatch:
        if self.after_s > 0:
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * self.poll_s + 1)

    def _run(self) -> None:
        # One warning per way of being cut off ("nothing" / "only routers"), once it has lasted after_s.
        state, since, warned = "start", time.monotonic(), None
        while not self._stop.wait(self.poll_s):
            try:
                nodes = reached(self.session)
            except zenoh.ZError:  # the session is closing
                return
            now = time.monotonic()
            why = _isolation(nodes, self.bus, self.after_s)
            if why is None:
                if warned is not None:
                    self.log.info("bus: reached %s", ", ".join(nodes))
                state, warned = "connected", None
                continue
            cut_off = "routers only" if nodes else "nothing"
            if cut_off != state:
                state, since = cut_off, (since if state == "start" else now)
            if warned != state and now - since >= self.after_s:
                self.log.warning(why)
                warned = state


def check_peers_meet(bus: BusConfig, timeout_s: float = 5.0) -> None:
    """Raise :class:`BusError` unless two sessions opened with ``bus`` see each other's liveliness
    within ``timeout_s``: the path any two services with these settings take."""
    key = keys.bus_check(uuid.uuid4().hex[:12])
    one, other = open_session(bus), open_session(bus)
    try:
        token = one.liveliness().declare_token(key)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in other.liveliness().get(key, timeout=0.25)):
                token.undeclare()
                return
            time.sleep(0.05)
        token.undeclare()
        nodes = reached(one)
    finally:
        one.close()
        other.close()
    if not nodes:
        raise BusError(unreachable_hint(bus, timeout_s))
    raise BusError(f"two Zenoh sessions that both reach the bus ({', '.join(nodes)}) did not reach each other "
                   f"within {timeout_s:.0f} s: {_peers_must_meet(bus)}")


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>`` on a port that was free a moment ago (for a private router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"
