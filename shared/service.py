"""What every service process shares: logging, one Zenoh session, a liveliness token, SIGTERM,
error reports and stats. A service subclasses :class:`Service` and fills in ``start`` and ``step``.

Usage::

    class Simulator(Service):
        name = "simulator"
        def start(self): ...        # declare publishers / subscribers
        def step(self) -> float:    # one unit of work; returns seconds to wait before the next
            ...

    def main(argv=None) -> int:
        return Simulator(load_config(SimConfig, argv, prog="ares sim")).run()
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass

import psutil
import zenoh

from shared import keys, limits
from shared.bus import BusError, ReachabilityWatch, open_session, unreachable_hint
from shared.codec import LAYOUTS, encode_message, json_encoding
from shared.config import ServiceConfig
from shared.messages import ErrorReport, ServiceStats

ERROR_REPORT_INTERVAL_S = 1.0


@dataclass(slots=True)
class _Fold:
    """Rejections of one (code, key) since its last report."""

    sent: float  # monotonic time of the last report
    pending: int = 0
    detail: str = ""


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(levelname)-7s %(name)s: %(message)s")
    logging.getLogger().setLevel(level.upper())


class Service:
    """Lifecycle of one service process; see the module docstring."""

    name: str = "service"

    def __init__(self, config: ServiceConfig) -> None:
        self.config = config
        self.instance = config.instance or f"{socket.gethostname()}-{os.getpid()}"
        self.log = logging.getLogger(f"ares.{self.name}")
        self.stop_event = threading.Event()
        self.counters: Counter[str] = Counter()
        self.gauges: dict[str, float] = {}
        self.session: zenoh.Session | None = None
        self._started_wall = time.time()
        self._error_pub: zenoh.Publisher | None = None
        self._stats_pub: zenoh.Publisher | None = None
        self._folds: dict[tuple[str, str], _Fold] = {}
        self._error_lock = threading.Lock()
        self._token = None
        self._process = psutil.Process()

    # --------------------------------------------------------------- to override
    @property
    def errors_key(self) -> str:
        return keys.errors(keys.service_token(self.name, self.instance))

    def start(self) -> None:
        """Declare publishers, subscribers and queryables."""

    def step(self) -> float:
        """One unit of work in the main thread; returns how long to wait before the next."""
        return 0.1

    def shutdown(self) -> None:
        """Release resources; called once after the main loop ends."""

    # --------------------------------------------------------------- lifecycle
    def run(self) -> int:
        setup_logging(self.config.log_level)
        self._install_signal_handlers()
        self.session = self._open_session()
        if self.session is None:  # stopped before its router came up
            return 0
        watch = ReachabilityWatch(self.session, self.config, self.log, self.config.warn_no_peer_s).start()
        try:
            self._token = self.session.liveliness().declare_token(keys.service_token(self.name, self.instance))
            # Reports and stats are few: ahead of bulk data in the transmit queues, so a congested link
            # drops frames before it drops the reports that count them (still DROP: never stall a service)
            self._error_pub = self.session.declare_publisher(self.errors_key, encoding=json_encoding(ErrorReport),
                                                             priority=zenoh.Priority.DATA_HIGH)
            self._stats_pub = self.session.declare_publisher(keys.service_stats(self.name, self.instance),
                                                             encoding=json_encoding(ServiceStats),
                                                             priority=zenoh.Priority.DATA_HIGH)
            self.start()
            self.log.info("%s %s running", self.name, self.instance)
            next_stats = time.monotonic() + self.config.stats_period_s
            while not self.stop_event.is_set():
                wait = self.step()
                self.flush_error_reports()
                if self.config.stats_period_s > 0 and time.monotonic() >= next_stats:
                    self.publish_stats()
                    next_stats = time.monotonic() + self.config.stats_period_s
                if wait > 0:
                    self.stop_event.wait(wait)
        finally:
            self.log.info("%s %s stopping", self.name, self.instance)
            try:
                self.shutdown()
            finally:
                self.flush_error_reports(force=True)
                self.publish_stats()
                if self._token is not None:
                    self._token.undeclare()
                watch.close()
                self.session.close()
        return 0

    def stop(self) -> None:
        self.stop_event.set()

    def _open_session(self) -> zenoh.Session | None:
        """Open the bus session. A client whose router is not up yet keeps trying once a second, as
        a peer does by itself, and warns like one; None if stopped first."""
        since, warned = time.monotonic(), False
        while True:
            try:
                return open_session(self.config)
            except BusError:
                waited = time.monotonic() - since
                if not warned and self.config.warn_no_peer_s and waited >= self.config.warn_no_peer_s:
                    self.log.warning(unreachable_hint(self.config, self.config.warn_no_peer_s))
                    warned = True
            if self.stop_event.wait(1.0):
                return None

    def _install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, _frame):
            self.log.info("received %s", signal.Signals(signum).name)
            self.stop()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    # --------------------------------------------------------------- reporting
    def report_error(self, code: str, detail: str, key: str = "", count: int = 1) -> None:
        """Count, log and publish ``count`` rejected inputs. Reports of one (code, key) are folded to
        at most one a second: what arrives in between is added up and sent by the main loop once the
        second is over (:meth:`flush_error_reports`), so the reports' counts always add up to the
        ``error.<code>`` counter. Details are clipped (shared.limits): nothing is echoed whole."""
        now = time.monotonic()
        with self._error_lock:
            self.counters[f"error.{code}"] += count
            fold = self._folds.get((code, key))
            if fold is not None and now - fold.sent < ERROR_REPORT_INTERVAL_S:
                fold.pending += count
                fold.detail = detail
                return
            if len(self._folds) >= limits.MAX_TRACKED_KEYS:  # many keys: send what is folded, forget the rest
                self._folds = {k: f for k, f in self._folds.items() if f.pending}
            self._folds[(code, key)] = _Fold(sent=now)
        self._publish_error(code, key, detail, count)

    def flush_error_reports(self, force: bool = False) -> None:
        """Send the counts folded into a (code, key) over the last second (all of them if ``force``)."""
        now = time.monotonic()
        due = []
        with self._error_lock:
            for (code, key), fold in list(self._folds.items()):
                if fold.pending and (force or now - fold.sent >= ERROR_REPORT_INTERVAL_S):
                    due.append((code, key, fold.detail, fold.pending))
                    fold.pending, fold.sent, fold.detail = 0, now, ""
                elif not fold.pending and now - fold.sent >= ERROR_REPORT_INTERVAL_S:
                    del self._folds[(code, key)]
        for code, key, detail, count in due:
            self._publish_error(code, key, detail, count)

    def _publish_error(self, code: str, key: str, detail: str, count: int) -> None:
        detail = limits.clip(detail)
        shown_key = limits.clip(key, limits.MAX_KEY_CHARS)
        self.log.warning("rejected input on %s: %s: %s%s", shown_key or "-", code, detail,
                         f" (x{count})" if count > 1 else "")
        if self._error_pub is not None:
            report = ErrorReport(service=self.name, instance=self.instance, key=shown_key, code=limits.clip(code, 64),
                                 detail=detail, wall_time=time.time(), count=count)
            try:
                self._error_pub.put(encode_message(report))
            except zenoh.ZError:  # session already closing
                pass

    def publish_stats(self) -> None:
        if self._stats_pub is None:
            return
        # memory, for soak tests and operators: resident set and the joint layouts remembered
        self.gauges["rss_mb"] = self._process.memory_info().rss / 2**20
        self.gauges["layouts_registered"] = float(len(LAYOUTS))
        stats = ServiceStats(service=self.name, instance=self.instance, wall_time=time.time(),
                             uptime_s=time.time() - self._started_wall, counters=dict(self.counters),
                             gauges=dict(self.gauges))
        try:
            self._stats_pub.put(encode_message(stats))
        except zenoh.ZError:  # session already closing
            pass
