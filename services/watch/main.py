"""``ares watch``: a live, compact table of recognition results, one row per stream × primitive.

Subscribes to ``recognition/{source}/{stream}/{primitive}`` (and the ``…/events`` beside them)
and redraws a table in place: P(C|X), log-likelihood ratio, decision, phase, the last frame's
seq and time, the result rate, and how many times the decision changed. Results are only
stored on arrival (the latest payload per row); decoding happens at redraw, so a classifier
publishing at tens of kHz does not overwhelm the viewer.

Run: ``ares watch`` · ``ares watch --stream robot/ares --primitive jab hook`` ·
``ares watch --duration-s 5 --plain`` (print one table at the end, e.g. into a log)
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh
from rich.console import Console
from rich.live import Live
from rich.table import Table

from shared import keys
from shared.bus import BusError, open_session, reached, unreachable_hint
from shared.codec import CodecError, decode_message
from shared.config import NO_PEER_WARNING_S, BusConfig, ConfigError, load_config
from shared.messages import RecognitionResult


@dataclass
class WatchConfig(BusConfig):
    """Show a live table of recognition results: one row per stream and primitive.

    Each row: P(C|X), the log-likelihood ratio, the decision, the phase, the last frame's seq and
    time, the result rate and how often the decision changed. Ctrl-C (or --duration-s) stops.

    examples:
      ares watch
      ares watch --stream robot/ares --primitive jab hook
      ares watch --duration-s 5 --plain
    """

    stream: list[str] = field(default_factory=list, metadata={"help": "streams to show as source/stream, e.g. robot/ares (default: all)"})
    primitive: list[str] = field(default_factory=list, metadata={"help": "primitives to show (default: all)"})
    refresh_hz: float = field(default=4.0, metadata={"help": "table redraws per second"})
    duration_s: float = field(default=0.0, metadata={"help": "stop after this long (0: until Ctrl-C)"})
    plain: bool = field(default=False, metadata={"help": "no live redraw: print the table once when stopping"})

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            for s in self.stream:
                parts = s.split("/")
                if len(parts) != 2:
                    raise ConfigError(f"--stream takes source/stream (e.g. robot/ares or mocap/*), got {s!r}")
                for p in parts:
                    if p != "*":
                        keys.chunk(p, "stream part")
            for p in self.primitive:
                if p != "*":
                    keys.chunk(p, "primitive")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if not 0.1 <= self.refresh_hz <= 60:
            raise ConfigError(f"refresh_hz must be in [0.1, 60], got {self.refresh_hz}")
        if self.duration_s < 0:
            raise ConfigError("duration_s must be ≥ 0")


def key_expressions(streams: Sequence[str], primitives: Sequence[str]) -> list[str]:
    """The recognition key expressions a filter selects (results only; events are beside them)."""
    return [f"recognition/{s}/{p}" for s in (streams or ["*/*"]) for p in (primitives or ["*"])]


@dataclass
class Row:
    payload: bytes = b""
    results: int = 0
    changes: int = 0
    first_wall: float = 0.0
    last_wall: float = 0.0


class Board:
    """Latest result per (stream, primitive), filled from Zenoh callbacks (thread-safe)."""

    def __init__(self) -> None:
        self.rows: dict[tuple[str, str], Row] = {}
        self.bad = 0
        self._lock = threading.Lock()

    @staticmethod
    def _row_key(key: str) -> tuple[str, str] | None:
        parts = key.split("/")
        if len(parts) not in (4, 5) or parts[0] != "recognition":
            return None
        return f"{parts[1]}/{parts[2]}", parts[3]

    def on_result(self, sample: zenoh.Sample) -> None:
        rk = self._row_key(str(sample.key_expr))
        if rk is None:
            return
        now = time.monotonic()
        with self._lock:
            row = self.rows.get(rk)
            if row is None:
                row = self.rows[rk] = Row(first_wall=now)
            row.payload = sample.payload.to_bytes()
            row.results += 1
            row.last_wall = now

    def on_event(self, sample: zenoh.Sample) -> None:
        rk = self._row_key(str(sample.key_expr))
        if rk is None:
            return
        with self._lock:
            row = self.rows.get(rk)
            if row is None:
                row = self.rows[rk] = Row(first_wall=time.monotonic())
            row.changes += 1

    def table(self, idle: str = "waiting for recognition results…") -> Table:
        """The table; ``idle`` is its caption while no result has arrived."""
        now = time.monotonic()
        with self._lock:
            items = sorted((k, Row(r.payload, r.results, r.changes, r.first_wall, r.last_wall))
                           for k, r in self.rows.items())
        table = Table(title="recognition", expand=False, show_edge=False, pad_edge=False)
        for name, justify in (("stream", "left"), ("primitive", "left"), ("P(C|X)", "right"), ("LLR", "right"),
                              ("decision", "center"), ("phase", "right"), ("seq", "right"), ("stamp s", "right"),
                              ("rate Hz", "right"), ("age s", "right"), ("changes", "right")):
            table.add_column(name, justify=justify, no_wrap=True)
        for (stream, primitive), row in items:
            if not row.payload:
                table.add_row(stream, primitive, *["-"] * 8, str(row.changes))
                continue
            try:
                r = decode_message(RecognitionResult, row.payload)
            except CodecError:
                self.bad += 1
                table.add_row(stream, primitive, "[red]bad payload[/]", *[""] * 7, str(row.changes))
                continue
            span = row.last_wall - row.first_wall
            rate = (row.results - 1) / span if span > 0 and row.results > 1 else 0.0
            decision = "[bold green]YES[/]" if r.decision else "[dim]no[/]"
            table.add_row(stream, primitive, f"{r.probability:.3f}", f"{r.log_likelihood_ratio:+.1f}", decision,
                          f"{r.phase:.2f}", str(r.seq), f"{r.stamp:.3f}", f"{rate:.0f}", f"{now - row.last_wall:.1f}",
                          str(row.changes))
        if not items:
            table.caption = idle
        return table


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(WatchConfig, argv, prog="ares watch")
    try:
        session = open_session(cfg)
    except BusError as exc:  # client mode and no router
        print(f"ares watch: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    board = Board()
    subs = []
    try:
        for kx in key_expressions(cfg.stream, cfg.primitive):
            subs.append(session.declare_subscriber(kx, board.on_result))
            subs.append(session.declare_subscriber(kx + "/events", board.on_event))
        deadline = time.monotonic() + cfg.duration_s if cfg.duration_s else None
        period = 1.0 / cfg.refresh_hz
        console = Console()

        opened = time.monotonic()

        def table() -> Table:
            if time.monotonic() - opened < NO_PEER_WARNING_S or reached(session):
                return board.table()
            return board.table(idle=unreachable_hint(cfg, NO_PEER_WARNING_S))

        def wait() -> bool:
            """Sleep one refresh period; False when it is time to stop."""
            remaining = period if deadline is None else min(period, deadline - time.monotonic())
            if remaining > 0:
                stop.wait(remaining)
            return not stop.is_set() and (deadline is None or time.monotonic() < deadline)

        if cfg.plain or not console.is_terminal:
            while wait():
                pass
        else:
            with Live(table(), console=console, refresh_per_second=cfg.refresh_hz, transient=False) as live:
                while wait():
                    live.update(table())
            return 0
        Console(width=160).print(table())
        sys.stdout.flush()
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
