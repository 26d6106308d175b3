"""``ares up``: start the stack — router, simulator, controller, one classifier process for the primitives, the
recorder — and restart any service that dies, at once (docs/reliability.md). ``ares down`` stops it;
``ares status [--json]`` lists each service: name, instance, pid, alive (its process runs and its
liveliness token is on the bus), restarts.

``ares up`` runs in the foreground (Ctrl-C or SIGTERM stops every service in order); ``--detach``
returns once the stack is started. State and logs live in ``--run-dir`` (default .cache/up):
``up.json`` and ``logs/<service>-<instance>.log``. With ``--credentials-dir DIR`` every service joins
as a client with ``DIR/<role>.cred`` (a deployment behind deploy/zenoh-router.json5, docs/security.md).

Run: ``ares up`` · ``ares up --detach --primitives jab hook`` · ``ares status --json`` · ``ares down``
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared import ares, keys
from shared.bus import BusError, open_session, reached
from shared.config import BusConfig, ConfigError, load_config
from shared.recognition.tracking_model import REALTIME_TIMING_JITTER_S
from shared.service import setup_logging
from shared.supervisor import STATE_FILE, AlreadyRunning, Spec, Supervisor, pid_alive, preload, read_state

REPO = Path(__file__).resolve().parents[2]
DEFAULT_RUN_DIR = REPO / ".cache" / "up"
PRIMITIVES = list(ares.PRIMITIVES)
ROUTER = "router"  # the one member without a liveliness token


def _run_dir_field():
    return field(default=str(DEFAULT_RUN_DIR), metadata={"help": "where the state file and the logs live",
                                                         "metavar": "DIR"})


@dataclass
class UpConfig(BusConfig):
    """Start the stack and restart any service that dies.

    Runs a router, the recorder, the simulator, the controller and one classifier hosting the primitives,
    each a fork of this supervisor, and starts one again at once when it dies; Ctrl-C or SIGTERM
    (ares down) stops them in order. State and logs in --run-dir (docs/reliability.md).

    examples:
      ares up
      ares up --detach --primitives jab hook --record ''
      ares up --mode client --router-config deploy/zenoh-router.json5 --users deploy/secrets/users.txt \
              --credentials-dir deploy/secrets
    """

    credentials: str | None = field(default=None, metadata={"cli": False})  # per role: --credentials-dir
    run_dir: str = _run_dir_field()
    router: bool = field(default=True, metadata={"help": "start a router on the first --connect endpoint "
                                                         "(--no-router: use one that runs already)"})
    router_config: str | None = field(default=None, metadata={
        "help": "Zenoh config of that router, e.g. deploy/zenoh-router.json5", "metavar": "FILE.json5"})
    users: str | None = field(default=None, metadata={"help": "that router's user dictionary (its --users)",
                                                      "metavar": "FILE"})
    credentials_dir: str | None = field(default=None, metadata={
        "help": "every service joins as a client with DIR/<role>.cred (see `ares credentials`)", "metavar": "DIR"})
    services: list[str] = field(default_factory=lambda: ["simulator", "controller", "classifier", "recorder"],
                                metadata={"help": "which services to run: simulator controller classifier recorder"})
    primitives: list[str] = field(default_factory=lambda: list(PRIMITIVES),
                                  metadata={"help": "the primitives the classifier hosts (one process)"})
    record: str = field(default="recordings/up-{time}.mcap", metadata={
        "help": "the recorder's MCAP file ({time}: its start; each restart starts a new file)"})
    rrd: str | None = field(default=None, metadata={"help": "the recorder's .rrd file too"})
    pace: str = field(default="realtime", metadata={"help": "the simulator's pace", "choices": ["realtime", "fast"]})
    detach: bool = field(default=False, metadata={"help": "return once started; the supervisor runs on"})
    stop_timeout_s: float = field(default=20.0, metadata={"help": "how long a service may take to stop on SIGTERM"})
    log_level: str = field(default="INFO", metadata={"help": "the supervisor's logging level"})

    def __post_init__(self) -> None:
        super().__post_init__()
        known = {"simulator", "controller", "classifier", "recorder"}
        if set(self.services) - known:
            raise ConfigError(f"unknown services {sorted(set(self.services) - known)}: choose from {sorted(known)}")
        if not self.connect:
            raise ConfigError("give the endpoint the services connect to (--connect)")
        if self.credentials_dir and not Path(self.credentials_dir).is_dir():
            raise ConfigError(f"{self.credentials_dir}: no such directory (make one with `ares credentials`)")
        if not self.stop_timeout_s > 0:
            raise ConfigError("stop_timeout_s must be > 0")
        for p in self.primitives:
            try:
                keys.chunk(p, "primitive")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None


def classifier_instance(primitives: Sequence[str]) -> str:
    """The classifier's instance name: the primitive's, or ``all`` for several."""
    return primitives[0] if len(primitives) == 1 else "all"


def specs_of(cfg: UpConfig) -> list[Spec]:
    """What ``ares up`` runs, in start order (stopped in reverse)."""
    run_dir = Path(cfg.run_dir)
    bus = ["--mode", cfg.mode, "--connect", *cfg.connect]
    if cfg.listen is not None:
        bus += ["--listen", *cfg.listen]
    if cfg.zenoh_config:
        bus += ["--zenoh-config", cfg.zenoh_config]

    def as_role(role: str) -> list[str]:
        return bus + (["--credentials", str(Path(cfg.credentials_dir) / f"{role}.cred")] if cfg.credentials_dir else [])

    specs = []
    if cfg.router:
        router = ["router", "--listen", cfg.connect[0]]
        router += ["--zenoh-config", cfg.router_config] if cfg.router_config else []
        router += ["--users", cfg.users] if cfg.users else []
        specs.append(Spec(ROUTER, ROUTER, tuple(router)))
    if "recorder" in cfg.services:  # first: it hears the others start
        rec = ["record", *as_role("recorder"), "--instance", "recorder", "--mcap", cfg.record]
        specs.append(Spec("recorder", "recorder", tuple(rec + (["--rrd", cfg.rrd] if cfg.rrd else []))))
    if "simulator" in cfg.services:
        specs.append(Spec("simulator", "sim", ("sim", *as_role("simulator"), "--instance", "sim", "--pace", cfg.pace)))
    if "controller" in cfg.services:
        journal = run_dir / "controller.journal.json"
        specs.append(Spec("controller", "controller", ("controller", *as_role("controller"), "--instance", "controller",
                                                        "--journal", str(journal))))
    if "classifier" in cfg.services:  # one process hosts them all (faster: docs/classifier-service.md)
        instance = classifier_instance(cfg.primitives)
        # a robot paced to the wall clock gets commands late under load: the tracking model allows for it
        timing = ["--option", f"timing_jitter_s={REALTIME_TIMING_JITTER_S}"] if cfg.pace == "realtime" else []
        specs.append(Spec("classifier", instance, ("classify", *cfg.primitives, *as_role("classifier"),
                                                   "--instance", instance, *timing)))
    return specs


def up(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(UpConfig, argv, prog="ares up")
    setup_logging(cfg.log_level)
    specs = specs_of(cfg)
    sup = Supervisor(specs, Path(cfg.run_dir), endpoint=cfg.connect[0])
    try:
        sup.lock()
    except AlreadyRunning as exc:
        print(f"ares up: {exc}", file=sys.stderr)
        return 2
    if cfg.detach:
        return _detach(sup, cfg)
    return _supervise(sup, cfg)


def _supervise(sup: Supervisor, cfg: UpConfig) -> int:
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    preload([c.spec for c in sup.children])  # before the first fork: children start without importing
    sup.start()
    print(f"ares up: {len(sup.children)} services on {cfg.connect[0]}; state {Path(cfg.run_dir) / STATE_FILE}, "
          f"logs {sup.log_dir}; `ares status`, `ares down`", flush=True)
    while not stop:
        time.sleep(sup.poll())
    exits = sup.stop(cfg.stop_timeout_s)
    print(json.dumps({"stopped": exits}), flush=True)
    return 0


def _detach(sup: Supervisor, cfg: UpConfig) -> int:
    """Fork the supervisor into its own session; return once its state file lists every service."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        os.setsid()
        out = os.open(Path(cfg.run_dir) / "up.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(out, 1)
        os.dup2(out, 2)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.write(write, b"x")
        os.close(write)
        code = 1
        try:
            code = _supervise(sup, cfg)
        finally:
            os._exit(code)
    os.close(write)
    os.read(read, 1)  # the supervisor is on its own
    os.close(read)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        state = read_state(Path(cfg.run_dir))
        if state and all(s["pid"] for s in state["services"]):
            print(f"ares up: supervisor pid {pid}; {len(state['services'])} services started on {cfg.connect[0]}; "
                  f"`ares status`, `ares down`")
            return 0
        if not pid_alive(pid):
            break
        time.sleep(0.05)
    print(f"ares up: the supervisor did not start; see {Path(cfg.run_dir) / 'up.log'}", file=sys.stderr)
    return 2


# ---------------------------------------------------------------------------------- ares down
@dataclass
class DownConfig:
    """Stop the stack `ares up` started.

    Sends SIGTERM to the supervisor of --run-dir, which stops every service in reverse start order,
    and waits until it is gone.

    examples:
      ares down
      ares down --run-dir /var/run/ares
    """

    run_dir: str = _run_dir_field()
    timeout_s: float = field(default=60.0, metadata={"help": "how long to wait for everything to stop"})


def down(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(DownConfig, argv, prog="ares down")
    state = read_state(Path(cfg.run_dir))
    if state is None:
        print(f"ares down: no `ares up` is running in {cfg.run_dir}", file=sys.stderr)
        return 1
    pid = state["supervisor"]["pid"]
    os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + cfg.timeout_s
    while pid_alive(pid):
        if time.monotonic() > deadline:
            print(f"ares down: supervisor {pid} still running after {cfg.timeout_s:g} s", file=sys.stderr)
            return 2
        time.sleep(0.05)
    print(f"ares down: stopped {len(state['services'])} services (supervisor pid {pid})")
    return 0


# -------------------------------------------------------------------------------- ares status
@dataclass
class StatusConfig(BusConfig):
    """List the services `ares up` runs.

    One row per service: name, instance, pid, alive (its process runs and its liveliness token is
    on the bus) and how often it was restarted; exit code 1 when one is not alive.

    examples:
      ares status
      ares status --json
      ares status --credentials deploy/secrets/observer.cred
    """

    mode: str = field(default="client", metadata={
        "help": "Zenoh mode (client: ask the router, which knows every token)"})
    connect: list[str] = field(default_factory=list, metadata={
        "help": "where to look for their liveliness tokens (default: the endpoint `ares up` uses)"})
    run_dir: str = _run_dir_field()
    json: bool = field(default=False, metadata={"help": "print a JSON list: name, instance, pid, alive, restarts"})
    timeout_s: float = field(default=2.0, metadata={"help": "how long to wait for liveliness tokens"})


def status(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(StatusConfig, argv, prog="ares status")
    state = read_state(Path(cfg.run_dir))
    if state is None:
        if cfg.json:
            print("[]")
        print(f"ares status: no `ares up` is running in {cfg.run_dir}", file=sys.stderr)
        return 1
    if not cfg.connect:
        cfg.connect = [state["supervisor"]["endpoint"]]
    tokens, nodes, why = _tokens(cfg)
    rows = []
    for s in state["services"]:
        running = isinstance(s["pid"], int) and pid_alive(s["pid"])
        on_bus = any(n.startswith("router ") for n in nodes) if s["name"] == ROUTER else \
            f"service/{s['name']}/{s['instance']}" in tokens
        rows.append({"name": s["name"], "instance": s["instance"], "pid": s["pid"], "alive": running and on_bus,
                     "restarts": s["restarts"]})
    if why:
        print(f"ares status: {why}: alive is false for every service", file=sys.stderr)
    if cfg.json:
        print(json.dumps(rows))
    else:
        print(f"{'NAME':<11} {'INSTANCE':<11} {'PID':>7}  {'ALIVE':<5}  RESTARTS")
        for r in rows:
            print(f"{r['name']:<11} {r['instance']:<11} {r['pid'] or '-':>7}  {'yes' if r['alive'] else 'NO':<5}  "
                  f"{r['restarts']}")
    return 0 if all(r["alive"] for r in rows) else 1


def _tokens(cfg: StatusConfig) -> tuple[set[str], list[str], str | None]:
    """Liveliness tokens under service/**, the nodes reached, and why none could be read."""
    try:
        session = open_session(cfg)
    except BusError as exc:
        return set(), [], str(exc)
    try:
        deadline = time.monotonic() + cfg.timeout_s
        tokens: set[str] = set()
        while time.monotonic() < deadline:  # a fresh session may need a moment: ask until the answer is stable
            seen = {str(r.ok.key_expr) for r in session.liveliness().get(keys.ALL_SERVICES, timeout=0.5)
                    if r.ok is not None}
            if seen and seen == tokens:
                break
            tokens |= seen
            time.sleep(0.1)
        nodes = reached(session)
    finally:
        session.close()
    return tokens, nodes, None if nodes else f"reached nothing at {', '.join(cfg.connect)}"
