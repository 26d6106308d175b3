"""``ares watch``: a live, compact table of recognition results, one row per stream × primitive.

Subscribes to the classifiers' combined results ``recognition/{source}/{stream}`` (one
RecognitionBatch per run of a stream's frames, every primitive a classifier hosts) and the
``…/{primitive}/events`` beside them, and redraws a table in place: probability, log-likelihood
ratio, decision, phase, the last frame's seq and time, the stream's classified frames per
second, results lost (gaps in the messages' counter) and how many times the decision changed.
Messages are only stored on arrival (the latest payload per stream; the counter is read from its
bytes); decoding happens at redraw, so a classifier publishing at tens of kHz does not overwhelm
the viewer, and it never subscribes to the per-primitive keys (which the classifier then does not
publish).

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
from shared.messages import RecognitionBatch


@dataclass
class WatchConfig(BusConfig):
    """Show a live table of recognition results: one row per stream and primitive.

    Each row: the primitive's probability, the log-likelihood ratio, the decision, the phase, the
    last frame's seq and time, the stream's classified frames per second, results lost and how
    often the decision changed (all read from the classifiers' combined results,
    recognition/{source}/{stream}). Ctrl-C (or --duration-s) stops.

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


def key_expressions(streams: Sequence[str]) -> list[str]:
    """The combined-result key expressions a stream filter selects (events are per primitive, beside them)."""
    return [f"recognition/{s}" for s in (streams or ["*/*"])]


_COUNTER = b'"counter":'


def counter_of(payload: bytes) -> int | None:
    """A RecognitionBatch's counter, read from its bytes without decoding it (None if absent)."""
    at = payload.find(_COUNTER)
    if at < 0:
        return None
    end = at + len(_COUNTER)
    stop = end
    while stop < len(payload) and 48 <= payload[stop] <= 57:
        stop += 1
    return int(payload[end:stop]) if stop > end else None


@dataclass
class Row:
    """One stream: its latest combined payload and what arrival alone tells."""

    payload: bytes = b""
    messages: int = 0
    lost: int = 0  # messages missing by the counter
    counter: dict[str, int] = field(default_factory=dict)  # by instance: the classifier's last counter
    first_wall: float = 0.0
    last_wall: float = 0.0
    first_seq: tuple[int, float] | None = None  # (seq, wall) at the first redraw that decoded it
    changes: dict[str, int] = field(default_factory=dict)  # per primitive, from the events keys


def _instance_of(payload: bytes) -> str:
    at = payload.find(b'"instance":"')
    if at < 0:
        return ""
    start = at + 12
    return payload[start:payload.find(b'"', start)].decode("utf-8", "replace")


class Board:
    """Latest combined result per stream, filled from Zenoh callbacks (thread-safe)."""

    def __init__(self, primitives: Sequence[str] = ()) -> None:
        self.rows: dict[str, Row] = {}
        self.primitives = set(p for p in primitives if p != "*")
        self.bad = 0
        self._lock = threading.Lock()

    @staticmethod
    def _stream_of(key: str) -> str | None:
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "recognition":
            return None
        return f"{parts[1]}/{parts[2]}"

    def on_result(self, sample: zenoh.Sample) -> None:
        stream = self._stream_of(str(sample.key_expr))
        if stream is None:
            return
        payload = sample.payload.to_bytes()
        counter = counter_of(payload)
        now = time.monotonic()
        with self._lock:
            row = self.rows.get(stream)
            if row is None:
                row = self.rows[stream] = Row(first_wall=now)
            row.payload = payload
            row.messages += 1
            row.last_wall = now
            if counter is not None:
                instance = _instance_of(payload)
                last = row.counter.get(instance)
                if last is not None and counter > last + 1:
                    row.lost += counter - last - 1
                row.counter[instance] = counter

    def on_event(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 5 or parts[4] != "events":
            return
        stream, primitive = f"{parts[1]}/{parts[2]}", parts[3]
        with self._lock:
            row = self.rows.get(stream)
            if row is None:
                row = self.rows[stream] = Row(first_wall=time.monotonic())
            row.changes[primitive] = row.changes.get(primitive, 0) + 1

    def table(self, idle: str = "waiting for recognition results…") -> Table:
        """The table; ``idle`` is its caption while no result has arrived."""
        now = time.monotonic()
        with self._lock:
            items = sorted((k, r) for k, r in self.rows.items())
            items = [(k, Row(r.payload, r.messages, r.lost, dict(r.counter), r.first_wall, r.last_wall, r.first_seq,
                             dict(r.changes))) for k, r in items]
        table = Table(title="recognition", expand=False, show_edge=False, pad_edge=False)
        for name, justify in (("stream", "left"), ("primitive", "left"), ("P", "right"), ("LLR", "right"),
                              ("decision", "center"), ("phase", "right"), ("seq", "right"), ("stamp s", "right"),
                              ("frames/s", "right"), ("age s", "right"), ("lost", "right"), ("changes", "right")):
            table.add_column(name, justify=justify, no_wrap=True)
        for stream, row in items:
            if not row.payload:
                for primitive, changes in sorted(row.changes.items()):
                    if not self.primitives or primitive in self.primitives:
                        table.add_row(stream, primitive, *["-"] * 9, str(changes))
                continue
            try:
                b = decode_message(RecognitionBatch, row.payload)
            except CodecError:
                self.bad += 1
                table.add_row(stream, "", "[red]bad payload[/]", *[""] * 9)
                continue
            with self._lock:
                live = self.rows.get(stream)
                if live is not None and live.first_seq is None:
                    live.first_seq = (b.seq[-1], now)
                first = live.first_seq if live is not None else None
            rate = (b.seq[-1] - first[0]) / (now - first[1]) if first and now > first[1] and b.seq[-1] > first[0] else 0.0
            last = len(b.seq) - 1
            for j, primitive in enumerate(b.primitives):
                if self.primitives and primitive not in self.primitives:
                    continue
                decision = "[bold green]YES[/]" if b.decision[last][j] else "[dim]no[/]"
                table.add_row(stream, primitive, f"{b.probability[last][j]:.3f}", f"{b.log_likelihood_ratio[last][j]:+.1f}",
                              decision, f"{b.phase[last][j]:.2f}", str(b.seq[last]), f"{b.stamp[last]:.3f}",
                              f"{rate:.0f}", f"{now - row.last_wall:.1f}", str(row.lost),
                              str(row.changes.get(primitive, 0)))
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
    board = Board(cfg.primitive)
    subs = []
    try:
        for kx in key_expressions(cfg.stream):
            subs.append(session.declare_subscriber(kx, board.on_result))
            for p in cfg.primitive or ["*"]:
                subs.append(session.declare_subscriber(f"{kx}/{p}/events", board.on_event))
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
