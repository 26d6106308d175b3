"""Benchmark of the classifier service beside raw zenoh-python on the same payloads, in one run.

Real processes on loopback: a Zenoh router in this process, a publisher process sending 132-joint
JointState frames (1,1xx bytes, stamped with its CLOCK_MONOTONIC at sending in the frame's
``stamp``), and either a bare zenoh-python process or the classifier service (ONE process hosting
the five primitives jab, hook, elbow, shield, uppercut: ``ares classify jab hook elbow shield
uppercut --model M``). This process subscribes to what comes back: the raw frames, the echo, or
the service's combined results (RecognitionBatch on ``recognition/mocap/{stream}``, every hosted
primitive for a run of frames; nothing subscribes to the per-primitive keys, so the service does
not publish them). A frame counts as delivered when its seq is in a result message of its stream
listing all five primitives; losses are sequence gaps (each stream's seq runs 0, 1, 2, …).

Phases (raw ones once, the service ones per model):

1. ``raw_zenoh_frames_per_s``: publisher → a bare zenoh-python subscriber process (counting in a
   callback), 50 streams round robin, congestion control BLOCK (nothing lost), as fast as the
   publisher goes for ``--duration`` s: frames received / (first frame sent → last received).
2. ``raw_echo_latency_ms``: one stream at 1 kHz for ``--latency-s`` s through a bare
   zenoh-python process that puts one 16-byte message (seq, stamp) per frame it hears (a
   callback, no work): arrival here − the frame's stamp.
3. service throughput: the same publisher and streams as 1 (frames and results BLOCK, so a
   shortfall is a lower rate, not a loss): frames delivered / (first frame sent → last result).
4. service latency at 1 kHz: as 2, through the service.
5. service at 20k: 50 streams at 20,000 frames/s for ``--soak-s`` s (60) with the recorder on
   (``ares record`` of mocap/**, recognition/*/* and service/** into MCAP); the publisher uses
   Zenoh's default congestion control DROP, as the simulator and replayer do, so anything that
   cannot keep up loses frames, and every loss is counted from sequence gaps.

Keys of the JSON object (the last line printed):

* ``benchmark``: "classifier_service".
* ``primitives``: 5 (hosted by the one service process); ``model``: the model the top-level
  figures are of (``--model``; with ``--model both`` the tracking model, and ``by_model`` has both).
* ``frames_per_s_received``: phase 3: frames classified for all five primitives whose result
  reached this process, per second from the first frame sent to the last result received
  (backlog included). ``throughput``: its counts — ``sent``, ``delivered``, ``lost`` (sent −
  delivered), ``incomplete_messages`` (result messages not listing all five primitives), ``span_s``,
  ``sent_per_s``, ``result_messages``, ``frames_per_message`` (mean),
  ``service_frames_in`` and ``service_dropped`` (the service's own counters).
* ``raw_zenoh_frames_per_s``: phase 1; ``raw``: its ``sent``, ``received``, ``span_s``.
* ``fraction_of_raw``: frames_per_s_received / raw_zenoh_frames_per_s.
* ``latency_ms``: phase 4, publish → result of every frame sent (a lost one counts as infinite):
  ``p50``, ``p99``, ``max`` (ms; null where a percentile falls on a loss), ``sent``, ``lost``.
* ``raw_echo_latency_ms``: phase 2, the same percentiles and counts.
* ``latency_ms_at_20k``: phase 5, the same over every frame sent in the soak.
* ``dropped_at_20k``: phase 5, frames sent whose result never arrived (sequence gaps and a missing
  tail, per stream). ``at_20k``: the soak's ``sent``, ``sent_per_s``, ``delivered``,
  ``result_messages``, ``frames_per_message`` (mean),
  ``counter_gaps`` (result messages missing: gaps in RecognitionBatch.counter), ``incomplete_messages``,
  ``service_dropped`` (gaps the service saw in its input), ``service_rss_mb`` (after 5 s, at the
  end), and ``recorder``: its ``received``, ``written``, ``seq_gaps`` (frames it never got),
  ``writer_full``, ``rss_mb`` (after 5 s, at the end, peak), ``exit_code``.
* ``raw_dropped_at_20k``: the control of phase 5 without the service: the same publisher, streams,
  rate and DROP into a bare subscriber process for min(soak, 20) s, frames it never got;
  ``raw_at_20k``: its ``sent``, ``sent_per_s``, ``received``, ``lost``, ``seconds``.
* ``rss_growth_percent``: the service's resident memory growth over the soak, from 5 s in to the
  end, in percent.
* ``by_model``: per model run, every key above that is about the service (``frames_per_s_received``,
  ``throughput``, ``fraction_of_raw``, ``latency_ms``, ``latency_ms_at_20k``, ``dropped_at_20k``,
  ``at_20k``, ``rss_growth_percent``, ``targets_met``).
* ``targets`` and ``met`` (of the top-level model): ``frames_per_s`` ≥ 50,000 with nothing lost;
  ``latency_p50_ms`` ≤ 0.3 and ≤ ``latency_p50_vs_echo`` (1.2) × the raw echo's p50; ``latency_p99_ms``
  ≤ 3 at 1 kHz; ``latency_p99_at_20k_ms`` ≤ 10; ``dropped_at_20k`` = 0 over ``soak_s`` ≥ 60 s;
  ``fraction_of_raw`` ≥ 0.3. ``met`` has one boolean per target name.
* ``streams``, ``frame_bytes``, ``cores``, ``load_average_1min``, ``durations_s``, ``wall_s``: streams
  of the throughput and soak phases, bytes of one frame, CPUs, the 1-minute load average
  (``before`` and ``after`` the run), the seconds each phase was asked for, the run's seconds.
* ``quick``: true for ``--quick`` (one model, short phases at low rates: a smoke test, whose
  figures mean nothing and whose targets are unmet by construction).

Run: ``.venv/bin/python benchmarks/classifier_service.py [--quick] [--model paper|tracking|both]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import orjson
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

import zenoh  # noqa: E402

from shared import ares  # noqa: E402
from shared.bus import client_config, free_tcp_endpoint, open_router, open_session  # noqa: E402
from shared.codec import JointState, decode_message, encode_joint_state  # noqa: E402
from shared.messages import ServiceStats  # noqa: E402

PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")
TARGETS = {"frames_per_s": 50_000, "latency_p50_ms": 0.3, "latency_p50_vs_echo": 1.2, "latency_p99_ms": 3.0,
           "latency_p99_at_20k_ms": 10.0, "dropped_at_20k": 0, "soak_s": 60.0, "fraction_of_raw": 0.3}
STREAMS = 50
FAST = 1e7  # an offered rate the publisher cannot reach: "as fast as it goes"
DRAIN_IDLE_S = 10.0
RECORDER_KEYS = ("mocap/**", "recognition/*/*", "service/**")
RECORDER_SETTLE = ("seq_gaps", "writer_full")
RAW_DROP_S = 20.0  # the raw control of the 20k soak (a third of it, to keep a full run within ~5 minutes)


# ------------------------------------------------------------------------------- helper processes
def frames_for(count: int = 200) -> np.ndarray:
    """(count, 132) Ares frames performing the jab's first exemplar (other DOFs at rest)."""
    from shared.primitive import PRIMITIVES_DIR, Primitive  # numba and scipy: seconds, so only here

    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    full = np.zeros((count, ares.DOF_COUNT))
    full[:, [ares.DOF_NAMES.index(d) for d in jab.dofs]] = jab.exemplar_trajectory(0, np.linspace(0.0, 1.0, count))
    return full


def run_publisher(args: argparse.Namespace) -> int:
    """Send frames at ``rate`` Hz round robin over ``streams`` streams for ``duration`` s, each
    stamped with CLOCK_MONOTONIC at sending; print one JSON line (sent, per stream, times)."""
    session = open_session(client_config(args.endpoint))
    congestion = zenoh.CongestionControl.BLOCK if args.congestion == "block" else zenoh.CongestionControl.DROP
    pubs = [session.declare_publisher(f"mocap/{args.prefix}{i:02d}/joint_states", congestion_control=congestion)
            for i in range(args.streams)]
    # one encoded frame per trajectory sample; per send only seq (bytes 8..16) and stamp (16..24) change
    templates = [bytearray(encode_joint_state(JointState(ares.DOF_NAMES, q, stream="bench"), names_inline=False))
                 for q in np.load(args.frames)]
    seqs = [0] * args.streams
    deadline = time.monotonic() + 15.0
    while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    total = int(args.rate * args.duration) if args.rate < FAST else None
    sent, start = 0, time.monotonic()
    stop_at = start + args.duration
    while True:
        now = time.monotonic()
        if now >= stop_at or (total is not None and sent >= total):
            break
        due = sent + 256 if total is None else min(total, int((now - start) * args.rate) + 1)
        while sent < due:
            s = sent % args.streams
            buf = templates[seqs[s] % len(templates)]
            buf[8:16] = seqs[s].to_bytes(8, "little", signed=True)
            buf[16:24] = np.float64(time.monotonic()).tobytes()
            pubs[s].put(bytes(buf))
            seqs[s] += 1
            sent += 1
        if total is not None:
            ahead = start + sent / args.rate - time.monotonic()
            if ahead > 0.0005:  # ahead of schedule: yield the core instead of spinning
                time.sleep(ahead)
    end = time.monotonic()
    time.sleep(args.linger_s)  # then close: Zenoh may tear a frame still queued (docs/classifier-service.md)
    session.close()
    print(json.dumps({"sent": sent, "per_stream": seqs, "start": start, "end": end, "rate": sent / (end - start),
                      "frame_bytes": len(templates[0])}))
    return 0


def run_bare(args: argparse.Namespace) -> int:
    """A bare zenoh-python process subscribed to every joint stream, told what to do on stdin, one
    command a line: ``count`` (count the frames heard in a callback), ``echo`` (per frame heard,
    put one 16-byte message, its seq and stamp, on bench/echo/{stream}), ``report`` (print the
    count and the last arrival, CLOCK_MONOTONIC as the publisher's stamps, then start over)."""
    session = open_session(client_config(args.endpoint))
    pubs: dict[str, zenoh.Publisher] = {}
    state = {"echo": False, "count": 0, "last": 0.0}

    def on_frame(sample: zenoh.Sample) -> None:
        if state["echo"]:
            key = str(sample.key_expr)
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = session.declare_publisher("bench/echo/" + key.split("/")[1])
            pub.put(sample.payload.to_bytes()[8:24])
        else:
            state["count"] += 1
            state["last"] = time.monotonic()

    sub = session.declare_subscriber("mocap/*/joint_states", zenoh.handlers.Callback(on_frame, indirect=False))
    print("ready", flush=True)
    try:
        for line in sys.stdin:
            command = line.strip()
            if command == "report":
                print(json.dumps({"received": state["count"], "last_arrival": state["last"]}), flush=True)
                state["count"], state["last"] = 0, 0.0
            elif command in ("echo", "count"):
                state["echo"] = command == "echo"
                print("ok", flush=True)
    finally:
        sub.undeclare()
        session.close()
    return 0


class Bare:
    """The bare zenoh-python process, started once for the raw phases."""

    def __init__(self, endpoint: str) -> None:
        self.proc = spawn([str(Path(__file__).resolve()), "--bare", "--endpoint", endpoint],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        if self.proc.stdout.readline().strip() != "ready":
            stop(self.proc)
            raise RuntimeError("the bare zenoh-python process did not start")

    def command(self, what: str) -> str:
        self.proc.stdin.write(what + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def report(self) -> dict:
        return json.loads(self.command("report"))

    def close(self) -> None:
        self.proc.stdin.close()
        stop(self.proc)


# ------------------------------------------------------------------------------- what comes back
class Arrivals:
    """Arrivals on a key expression, timed in the callback (a callback wakes ~50 µs sooner than a
    channel's recv, measured). ``kind``: "frames" (count only), "echo" (seq, stamp) or "batch"
    (RecognitionBatch: seq and stamp lists, counter). Per stream: frames delivered and seq gaps."""

    def __init__(self, session: zenoh.Session, key: str, kind: str, primitives: int = 0) -> None:
        self.kind, self.primitives = kind, primitives
        self.lock = threading.Lock()
        self.latencies: list[float] = []
        self.count = 0  # frames delivered
        self.messages = 0
        self.first_arrival = 0.0
        self.last_arrival = 0.0
        self.next_seq: dict[str, int] = {}
        self.gaps = 0
        self.counter_gaps = 0
        self.incomplete = 0  # result messages not listing every primitive
        self._counter: dict[tuple[str, str], int] = {}
        self._sub = session.declare_subscriber(key, zenoh.handlers.Callback(self._on, indirect=False))

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        if self.kind == "frames":
            self.count += 1
            self.last_arrival = now
            return
        p = sample.payload.to_bytes()
        stream = str(sample.key_expr).rsplit("/", 1)[1]
        with self.lock:  # Zenoh may call back from more than one thread
            if self.kind == "echo":
                seqs = [int.from_bytes(p[0:8], "little", signed=True)]
                stamps = [float(np.frombuffer(p, "<f8", 1, 8)[0])]
            else:
                seqs, stamps = self._batch_fields(p, stream)
            if not self.messages:
                self.first_arrival = now
            self.messages += 1
            self.last_arrival = now
            self.count += len(seqs)
            self.latencies.extend([now - s for s in stamps])
            expect = self.next_seq.get(stream, 0)
            if seqs[0] != expect or seqs[-1] - seqs[0] + 1 != len(seqs):
                last = expect - 1
                for s in seqs:
                    self.gaps += max(0, s - last - 1)
                    last = s
            self.next_seq[stream] = seqs[-1] + 1

    def _batch_fields(self, p: bytes, stream: str) -> tuple[list[int], list[float]]:
        """seq and stamp of a RecognitionBatch without decoding all of it (the arrays of results
        are most of the bytes; the first message of a stream and instance is decoded whole)."""
        i = p.index(b'"seq":') + 6
        seqs = orjson.loads(p[i:p.index(b"]", i) + 1])
        i = p.index(b'"stamp":') + 8
        stamps = orjson.loads(p[i:p.index(b"]", i) + 1])
        i = p.index(b'"counter":') + 10
        counter = int(p[i:p.index(b",", i)])
        i = p.index(b'"instance":') + 11
        instance = p[i:p.index(b",", i)].decode()
        key = (instance, stream)
        last = self._counter.get(key)
        if last is None:
            if len(orjson.loads(p)["primitives"]) != self.primitives:
                self.incomplete += 1
        elif counter != last + 1:
            self.counter_gaps += max(0, counter - last - 1)
        self._counter[key] = counter
        return seqs, stamps

    def lost(self, per_stream_sent: dict[str, int]) -> int:
        """Frames sent and never delivered: gaps plus each stream's missing tail."""
        with self.lock:
            tail = sum(max(0, n - self.next_seq.get(stream, 0)) for stream, n in per_stream_sent.items())
            return self.gaps + tail

    def close(self) -> None:
        self._sub.undeclare()


def percentiles_ms(latencies_s: list[float], expected: int) -> dict:
    """p50/p99/max in ms over ``expected`` samples, the missing ones (lost) as infinite; a
    percentile that falls on a lost sample is None (JSON null)."""
    lost = max(0, expected - len(latencies_s))
    values = np.concatenate([np.sort(np.asarray(latencies_s, dtype=float)), np.full(lost, np.inf)])
    if values.size == 0:
        return {"p50": None, "p99": None, "max": None, "sent": expected, "lost": lost}

    def pick(q: float) -> float | None:
        v = float(np.percentile(values, q, method="inverted_cdf"))  # an actual sample, no interpolation
        return round(v * 1e3, 4) if np.isfinite(v) else None

    return {"p50": pick(50), "p99": pick(99), "max": pick(100), "sent": expected, "lost": lost}


class StatsWatch:
    """Latest ServiceStats per service/instance (service/*/*/stats)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.latest: dict[str, ServiceStats] = {}
        self._sub = session.declare_subscriber("service/*/*/stats", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        st = decode_message(ServiceStats, sample.payload.to_bytes())
        self.latest[f"{st.service}/{st.instance}"] = st

    def counters(self, member: str) -> dict[str, int]:
        st = self.latest.get(member)
        return dict(st.counters) if st else {}

    def settled(self, member: str, timeout: float = 10.0, names: tuple[str, ...] | None = None) -> dict[str, int]:
        """The member's counters once two stats periods agree (on ``names``, default all)."""
        last, deadline = None, time.monotonic() + timeout
        while time.monotonic() < deadline:
            now = self.counters(member)
            if last is not None and ({k: now.get(k) for k in names} == {k: last.get(k) for k in names}
                                     if names else now == last):
                return now
            last = now
            time.sleep(0.25)  # > the stats period (0.2 s)
        return last or {}


# ------------------------------------------------------------------------------- orchestration
def spawn(args: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, text=True, **kw)


def stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


FRAMES_FILE: list[Path] = []  # the publisher's frames (.npy), written once by main()


def publish(endpoint: str, rate: float, streams: int, duration: float, prefix: str, congestion: str = "block") -> dict:
    cmd = [str(Path(__file__).resolve()), "--publisher", "--endpoint", endpoint, "--frames", str(FRAMES_FILE[0]),
           "--rate", str(rate),
           "--streams", str(streams), "--duration", str(duration), "--prefix", prefix, "--congestion", congestion]
    proc = spawn(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out, _ = proc.communicate(timeout=duration + 120)
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"publisher failed ({proc.returncode}): {out[-2000:]}")
    sent = json.loads(lines[-1])
    sent["streams"] = {f"{prefix}{i:02d}": n for i, n in enumerate(sent.pop("per_stream"))}
    return sent


def drain(arrivals: Arrivals, expected: int, idle_s: float = DRAIN_IDLE_S) -> None:
    """Wait until ``expected`` frames were delivered, or nothing new came for ``idle_s``."""
    seen, idle_since = -1, time.monotonic()
    while arrivals.count < expected:
        if arrivals.count != seen:
            seen, idle_since = arrivals.count, time.monotonic()
        elif time.monotonic() - idle_since > idle_s:
            return
        time.sleep(0.02)


def wait_until(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def raw_throughput(bare: Bare, endpoint: str, duration: float) -> dict:
    """Publisher process → the bare subscriber process (as the service is a process of its own)."""
    bare.command("count")
    bare.report()
    time.sleep(0.3)
    sent = publish(endpoint, FAST, STREAMS, duration, prefix="r")
    time.sleep(0.5)  # BLOCK: everything sent is in flight or arrived; let it arrive
    got = bare.report()
    span = got["last_arrival"] - sent["start"]
    return {"frames_per_s": got["received"] / span, "sent": sent["sent"], "received": got["received"],
            "span_s": round(span, 3), "frame_bytes": sent["frame_bytes"]}


def raw_drop(bare: Bare, endpoint: str, rate: float, duration: float) -> dict:
    """Phase 5's load (50 streams, ``rate`` frames/s, congestion control DROP) into the bare
    subscriber process: what zenoh-python itself loses at that rate on this machine."""
    bare.command("count")
    bare.report()
    sent = publish(endpoint, rate, STREAMS, duration, prefix="d", congestion="drop")
    time.sleep(0.5)
    got = bare.report()
    return {"sent": sent["sent"], "sent_per_s": round(sent["rate"], 1), "received": got["received"],
            "lost": sent["sent"] - got["received"], "seconds": duration}


def raw_echo(bare: Bare, endpoint: str, session: zenoh.Session, duration: float) -> dict:
    bare.command("echo")
    arrivals = Arrivals(session, "bench/echo/*", "echo")
    time.sleep(0.3)
    sent = publish(endpoint, 1000, 1, duration, prefix="e")
    drain(arrivals, sent["sent"])
    arrivals.close()
    bare.command("count")
    return percentiles_ms(arrivals.latencies, sent["sent"])


class Service:
    """The classifier service: one process hosting the five primitives with one model."""

    def __init__(self, endpoint: str, stats: StatsWatch, model: str, extra: list[str]) -> None:
        self.instance = f"bench-{model}"
        self.member = f"classifier/{self.instance}"
        self.stats = stats
        self.proc = spawn(["-m", "services.classifier", *PRIMITIVES, "--model", model, "--connect", endpoint,
                           "--instance", self.instance, "--stats-period-s", "0.2", "--subscribe", "mocap/*/joint_states",
                           "--block-results", "--log-level", "WARNING", *extra])
        if not wait_until(lambda: self.member in stats.latest or self.proc.poll() is not None, 300):
            raise RuntimeError(f"classifier ({model}) did not start")
        if self.proc.poll() is not None:
            raise RuntimeError(f"classifier ({model}) exited with {self.proc.returncode}")

    def rss_mb(self) -> float:
        return psutil.Process(self.proc.pid).memory_info().rss / 2**20

    def close(self) -> None:
        stop(self.proc)


def service_run(endpoint: str, session: zenoh.Session, svc: Service, rate: float, streams: int, duration: float,
                prefix: str, congestion: str = "block", during=None) -> tuple[dict, Arrivals]:
    """Frames through the service; ``during(sent_thread_alive)`` runs in this thread while sending."""
    arrivals = Arrivals(session, f"recognition/mocap/{prefix}$*", "batch", len(PRIMITIVES))
    before = svc.stats.settled(svc.member)
    time.sleep(0.3)
    result: dict = {}
    sender = threading.Thread(target=lambda: result.update(publish(endpoint, rate, streams, duration, prefix,
                                                                       congestion)))
    sender.start()
    if during is not None:
        during(sender)
    sender.join()
    if "sent" not in result:
        raise RuntimeError("publisher failed")
    # with DROP, lost frames never come: a shorter wait for nothing new
    drain(arrivals, result["sent"], DRAIN_IDLE_S if congestion == "block" else 2.0)
    arrivals.close()
    after = svc.stats.settled(svc.member)
    result["lost"] = arrivals.lost(result["streams"])
    result["service"] = {k: after.get(k, 0) - before.get(k, 0) for k in ("frames_in", "dropped")}
    return result, arrivals


def service_throughput(endpoint, session, svc: Service, duration: float) -> dict:
    sent, got = service_run(endpoint, session, svc, FAST, STREAMS, duration, prefix="t")
    span = (got.last_arrival or sent["end"]) - sent["start"]
    return {"frames_per_s_received": got.count / span, "sent": sent["sent"], "delivered": got.count,
            "lost": sent["lost"], "incomplete_messages": got.incomplete, "span_s": round(span, 3),
            "sent_per_s": round(sent["rate"], 1), "result_messages": got.messages,
            "frames_per_message": round(got.count / max(1, got.messages), 2),
            "service_frames_in": sent["service"]["frames_in"], "service_dropped": sent["service"]["dropped"]}


def service_latency(endpoint, session, svc: Service, duration: float) -> dict:
    sent, got = service_run(endpoint, session, svc, 1000, 1, duration, prefix="l")
    return percentiles_ms(got.latencies, sent["sent"])


def service_soak(endpoint, session, stats: StatsWatch, svc: Service, rate: float, duration: float,
                 tmp: Path) -> dict:
    """20k frames/s over 50 streams for ``duration`` s, publisher DROP, with the recorder on."""
    recorder_instance = f"bench-rec-{svc.instance}"
    rec_member = f"recorder/{recorder_instance}"
    rec = spawn(["-m", "services.recorder", "--connect", endpoint, "--mcap", str(tmp / f"{svc.instance}.mcap"),
                 "--keys", *RECORDER_KEYS, "--no-liveliness", "--instance", recorder_instance,
                 "--stats-period-s", "0.2", "--log-level", "WARNING"])
    rss: dict[str, list[float]] = {"service": [], "recorder": []}
    rec_ps = None
    try:
        if not wait_until(lambda: rec_member in stats.latest or rec.poll() is not None, 120) or rec.poll() is not None:
            raise RuntimeError("recorder did not start")
        rec_ps = psutil.Process(rec.pid)
        # the recorder records service/** (its own stats too): received and written never stand still
        rec_before = stats.settled(rec_member, names=RECORDER_SETTLE)

        def sample_memory(sender: threading.Thread) -> None:
            t0 = time.monotonic()
            while sender.is_alive():
                if time.monotonic() - t0 >= min(5.0, duration / 3):
                    rss["service"].append(svc.rss_mb())
                    rss["recorder"].append(rec_ps.memory_info().rss / 2**20)
                time.sleep(0.5)

        sent, got = service_run(endpoint, session, svc, rate, STREAMS, duration, prefix="z", congestion="drop",
                                during=sample_memory)
        rec_after = stats.settled(rec_member, names=RECORDER_SETTLE)
    finally:
        code = stop(rec)
    rec_counts = {k: rec_after.get(k, 0) - rec_before.get(k, 0) for k in ("received", "seq_gaps", "writer_full")}
    rec_counts["written"] = rec_after.get("written", 0) - rec_before.get("written", 0)
    svc_rss, rec_rss = rss["service"] or [svc.rss_mb()], rss["recorder"] or [0.0]
    return {
        "latency_ms_at_20k": percentiles_ms(got.latencies, sent["sent"]),
        "dropped_at_20k": sent["lost"],
        "rss_growth_percent": round(100.0 * (svc_rss[-1] - svc_rss[0]) / svc_rss[0], 2),
        "at_20k": {"sent": sent["sent"], "sent_per_s": round(sent["rate"], 1), "delivered": got.count,
                   "result_messages": got.messages, "frames_per_message": round(got.count / max(1, got.messages), 2),
                   "counter_gaps": got.counter_gaps, "incomplete_messages": got.incomplete,
                   "service_dropped": sent["service"]["dropped"],
                   "service_rss_mb": [round(svc_rss[0], 1), round(svc_rss[-1], 1)],
                   "recorder": {**rec_counts, "rss_mb": [round(rec_rss[0], 1), round(rec_rss[-1], 1),
                                                          round(max(rec_rss), 1)], "exit_code": code}},
    }


def met(figures: dict, echo: dict, soak_s: float, quick: bool) -> dict[str, bool]:
    lat, at20 = figures["latency_ms"], figures["latency_ms_at_20k"]
    p50, p99, p99_20 = lat["p50"], lat["p99"], at20["p99"]
    echo_p50 = echo["p50"]
    return {
        "frames_per_s": bool(not quick and figures["frames_per_s_received"] >= TARGETS["frames_per_s"]
                             and figures["throughput"]["lost"] == 0),
        "latency_p50_ms": p50 is not None and p50 <= TARGETS["latency_p50_ms"],
        "latency_p50_vs_echo": p50 is not None and echo_p50 is not None
                               and p50 <= TARGETS["latency_p50_vs_echo"] * echo_p50,
        "latency_p99_ms": p99 is not None and p99 <= TARGETS["latency_p99_ms"],
        "latency_p99_at_20k_ms": bool(not quick and p99_20 is not None and p99_20 <= TARGETS["latency_p99_at_20k_ms"]),
        "dropped_at_20k": bool(not quick and figures["dropped_at_20k"] == 0 and soak_s >= TARGETS["soak_s"]),
        "soak_s": soak_s >= TARGETS["soak_s"],
        "fraction_of_raw": bool(not quick and figures["fraction_of_raw"] >= TARGETS["fraction_of_raw"]),
    }


def note(what: str, value, wall0: float) -> None:
    """Progress on stderr: a phase's figures and the run's seconds so far."""
    print(json.dumps({what: value, "at_s": round(time.monotonic() - wall0, 1)}), file=sys.stderr)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--bare", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--prefix", default="s", help=argparse.SUPPRESS)
    parser.add_argument("--frames", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=FAST, help=argparse.SUPPRESS)
    parser.add_argument("--streams", type=int, default=STREAMS, help=argparse.SUPPRESS)
    parser.add_argument("--congestion", choices=("block", "drop"), default="block", help=argparse.SUPPRESS)
    parser.add_argument("--linger-s", type=float, default=0.2, help=argparse.SUPPRESS)
    parser.add_argument("--model", choices=("paper", "tracking", "both"), default="both",
                        help="recognizer model(s) the service runs (default both, one after the other)")
    parser.add_argument("--duration", type=float, default=8.0, help="seconds of sending in each throughput phase")
    parser.add_argument("--latency-s", type=float, default=5.0, help="seconds of each 1 kHz latency phase")
    parser.add_argument("--soak-s", type=float, default=TARGETS["soak_s"], help="seconds of the 20k phase")
    parser.add_argument("--soak-rate", type=float, default=20_000.0, help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="one model, ~1 s phases at low rates (smoke test)")
    parser.add_argument("--classifier-args", default="", help="extra flags for the classifier process")
    args = parser.parse_args()
    if args.publisher:
        return run_publisher(args)
    if args.bare:
        return run_bare(args)

    wall0 = time.monotonic()
    load_before = os.getloadavg()[0]
    if args.quick:
        models = ["tracking" if args.model == "both" else args.model]
        args.duration, args.latency_s, args.soak_s, args.soak_rate = 0.5, 0.5, 1.0, 2000.0
    else:
        models = ["paper", "tracking"] if args.model == "both" else [args.model]
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    stats = StatsWatch(session)
    tmp = Path(tempfile.mkdtemp(prefix="ares-bench-classifier-"))
    FRAMES_FILE.append(tmp / "frames.npy")
    np.save(FRAMES_FILE[0], frames_for())
    by_model: dict[str, dict] = {}
    try:
        bare = Bare(endpoint)
        try:
            raw = raw_throughput(bare, endpoint, args.duration)
            note("raw", raw, wall0)
            echo = raw_echo(bare, endpoint, session, args.latency_s)
            note("raw_echo_latency_ms", echo, wall0)
            raw20 = raw_drop(bare, endpoint, args.soak_rate, min(args.soak_s, RAW_DROP_S))
            note("raw_at_20k", raw20, wall0)
        finally:
            bare.close()
        for model in models:
            svc = Service(endpoint, stats, model, args.classifier_args.split())
            note(model, "started", wall0)
            try:
                thr = service_throughput(endpoint, session, svc, args.duration)
                note(model, thr, wall0)
                lat = service_latency(endpoint, session, svc, args.latency_s)
                note(model, {"latency_ms": lat}, wall0)
                soak = service_soak(endpoint, session, stats, svc, args.soak_rate, args.soak_s, tmp)
                note(model, soak, wall0)
            finally:
                svc.close()
            figures = {"frames_per_s_received": round(thr.pop("frames_per_s_received"), 1), "throughput": thr,
                       "fraction_of_raw": round(thr["delivered"] / thr["span_s"] / raw["frames_per_s"], 4),
                       "latency_ms": lat, **soak}
            figures["targets_met"] = met(figures, echo, args.soak_s, args.quick)
            by_model[model] = figures
            for f in tmp.glob("*.mcap"):  # a 60 s soak writes about a GB
                f.unlink()
    finally:
        session.close()
        router.close()
    model = "tracking" if "tracking" in by_model else models[0]
    top = dict(by_model[model])
    top_met = top.pop("targets_met")
    result = {
        "benchmark": "classifier_service",
        "primitives": len(PRIMITIVES),
        "model": model,
        "frames_per_s_received": top["frames_per_s_received"],
        "raw_zenoh_frames_per_s": round(raw["frames_per_s"], 1),
        "fraction_of_raw": top["fraction_of_raw"],
        "latency_ms": top["latency_ms"],
        "raw_echo_latency_ms": echo,
        "latency_ms_at_20k": top["latency_ms_at_20k"],
        "dropped_at_20k": top["dropped_at_20k"],
        "rss_growth_percent": top["rss_growth_percent"],
        "throughput": top["throughput"],
        "raw": {k: raw[k] for k in ("sent", "received", "span_s")},
        "raw_dropped_at_20k": raw20["lost"],
        "raw_at_20k": raw20,
        "at_20k": top["at_20k"],
        "by_model": by_model,
        "targets": TARGETS,
        "met": top_met,
        "streams": STREAMS,
        "frame_bytes": raw["frame_bytes"],
        "cores": os.cpu_count(),
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "durations_s": {"throughput": args.duration, "latency": args.latency_s, "soak": args.soak_s},
        "wall_s": round(time.monotonic() - wall0, 1),
        "quick": args.quick,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
