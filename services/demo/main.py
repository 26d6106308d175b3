"""``ares demo``: the whole system end to end, as separate processes on one Zenoh router.

It starts a router (inside this process), the MuJoCo simulator, the controller, one classifier per
primitive and the recorder; asks the controller to perform each of the five primitives at a target
inside its exemplar range; replays a short piece of human motion capture (when ``--mocap`` names a
file, by default the boxing clip in ``../shared/mocap`` if present); then stops every process with
SIGTERM and prints what each classifier decided during each movement, as a table and one JSON line.
The MCAP and Rerun recordings land in ``--out``.

Run: ``ares demo`` · then ``.venv/bin/rerun recordings/demo-<time>/demo.rrd`` to watch it.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import zenoh

from services.demo.stack import REPO, Stack
from services.perform.main import perform
from shared import keys
from shared.bus import BusError
from shared.codec import CodecError, decode_message
from shared.config import DEFAULT_ENDPOINT
from shared.messages import ControllerEvent, PerformRequest, RecognitionResult
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.service import setup_logging

log = logging.getLogger("ares.demo")
PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")
DEFAULT_MOCAP = REPO.parent / "shared" / "mocap" / "bandai-namco-1" / "dataset-1_punch_normal_002.bvh"


@dataclass
class Observations:
    """Controller events and recognition results heard on the bus, by stream."""

    events: list[ControllerEvent] = field(default_factory=list)
    results: dict[tuple[str, str, str], list[tuple[float, bool, float]]] = field(default_factory=lambda: defaultdict(list))
    lock: threading.Lock = field(default_factory=threading.Lock)
    finished: threading.Condition = field(default_factory=threading.Condition)

    def on_event(self, sample) -> None:
        try:
            event = decode_message(ControllerEvent, sample.payload.to_bytes())
        except CodecError:
            return
        with self.finished:
            self.events.append(event)
            self.finished.notify_all()

    def on_result(self, sample) -> None:
        try:
            r = decode_message(RecognitionResult, sample.payload.to_bytes())
        except CodecError:
            return
        with self.lock:
            self.results[(r.source, r.stream, r.primitive)].append((r.stamp, r.decision, r.probability))

    def wait_end(self, request_id: str, timeout: float) -> ControllerEvent | None:
        def ended():
            return next((e for e in self.events if e.id == request_id and e.kind in ("finished", "preempted")), None)

        with self.finished:
            self.finished.wait_for(lambda: ended() is not None, timeout)
            return ended()

    def decided_fraction(self, source: str, stream: str, primitive: str, start: float, end: float) -> float | None:
        with self.lock:
            rows = [d for t, d, _ in self.results.get((source, stream, primitive), []) if start <= t <= end]
        return float(np.mean(rows)) if rows else None


def target_inside(primitive: Primitive, rng: np.random.Generator) -> list[float]:
    """A target between the exemplars: a random convex mix of their adverb points."""
    weights = rng.dirichlet(np.ones(len(primitive.exemplars)))
    return (weights @ primitive.exemplar_adverbs).round(4).tolist()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ares demo", description=__doc__.split("\n")[0])
    parser.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="where the demo's router listens")
    parser.add_argument("--out", default=None, help="output folder (default recordings/demo-<UTC time>)")
    parser.add_argument("--mocap", default=str(DEFAULT_MOCAP), help="mocap file to replay ('' = none)")
    parser.add_argument("--rounds", type=int, default=1, help="how many times to perform the five primitives")
    parser.add_argument("--seed", type=int, default=7, help="seed of the random targets")
    parser.add_argument("--no-rrd", action="store_true", help="record MCAP only")
    args = parser.parse_args(argv)
    setup_logging("INFO")

    out = Path(args.out or REPO / "recordings" / f"demo-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}")
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    primitives = {name: Primitive.load(PRIMITIVES_DIR / f"{name}.json") for name in PRIMITIVES}
    obs = Observations()
    summary: dict = {"out": str(out), "movements": [], "mocap": None}

    try:
        stack = Stack(args.endpoint, out / "logs")
    except zenoh.ZError as exc:
        print(f"ares demo: cannot start the demo's router on {args.endpoint} ({exc}).\n"
              "Is another router or demo running there? Pass --endpoint tcp/127.0.0.1:<free port>.", file=sys.stderr)
        return 2
    except BusError as exc:
        print(f"ares demo: the bus does not carry data on this host: {exc}", file=sys.stderr)
        return 2
    status = 0
    try:
        stack.session.declare_subscriber(keys.events("ares"), obs.on_event)
        stack.session.declare_subscriber(keys.ALL_RECOGNITION.replace("**", "*/*/*"), obs.on_result)
        record_args = ["--mcap", str(out / "demo.mcap")] + ([] if args.no_rrd else ["--rrd", str(out / "demo.rrd")])
        stack.start("recorder", *record_args)
        stack.start("simulator", "--pace", "realtime")
        stack.start("controller")
        for name in PRIMITIVES:
            stack.start("classifier", name, instance=name)
        log.info("waiting for %d services (first start compiles numba kernels: up to a minute)", len(stack.members))
        try:
            stack.wait_ready(timeout=180)
        except (RuntimeError, TimeoutError) as exc:
            print(f"ares demo: {exc}", file=sys.stderr)
            return 2

        for _ in range(args.rounds):
            for name, prim in primitives.items():
                target = target_inside(prim, rng)
                reply = perform(stack.session, "ares", PerformRequest(primitive=name, target=target), timeout_s=15)
                if reply is None or not reply.accepted:
                    log.error("%s was not accepted: %s", name, reply)
                    status = 1
                    continue
                end = obs.wait_end(reply.id, timeout=15)
                start = next((e.sim_time for e in obs.events if e.id == reply.id and e.kind == "started"), None)
                row = {"primitive": name, "target": target, "id": reply.id,
                       "duration_s": reply.duration_s, "ended": end.kind if end else "timeout"}
                if end is not None and start is not None:
                    time.sleep(0.3)  # let the last recognition results of the movement arrive
                    row["recognized_fraction"] = {
                        p: obs.decided_fraction("robot", "ares", p, start, end.sim_time) for p in PRIMITIVES
                    }
                else:
                    status = 1
                summary["movements"].append(row)

        mocap = Path(args.mocap) if args.mocap else None
        if mocap is not None and mocap.exists():
            replay = stack.start("replayer", str(mocap), "--stream", "human", instance="human")
            replay.proc.wait(timeout=120)
            time.sleep(0.5)
            with obs.lock:
                counts = {p: len(obs.results.get(("mocap", "human", p), [])) for p in PRIMITIVES}
                fired = {p: int(sum(d for _, d, _ in obs.results.get(("mocap", "human", p), []))) for p in PRIMITIVES}
            summary["mocap"] = {"file": str(mocap), "exit_code": replay.proc.returncode,
                                "frames_classified": counts, "frames_recognized": fired}
        elif mocap is not None:
            log.warning("mocap file %s not found; skipping the replay", mocap)
    finally:
        codes = stack.stop()
        summary["exit_codes"] = codes
        if any(c != 0 for c in codes.values()):
            status = 1

    print_table(summary)
    summary["files"] = sorted(str(p.relative_to(out)) for p in out.iterdir() if p.is_file())
    print(json.dumps(summary))
    return status


def print_table(summary: dict) -> None:
    header = f"{'performed':<10} {'ended':<9}" + "".join(f"{p:>9}" for p in PRIMITIVES)
    print("\nFraction of the movement's frames each classifier recognized (robot/ares):")
    print(header)
    for row in summary["movements"]:
        fr = row.get("recognized_fraction") or {}
        cells = "".join(f"{'-' if fr.get(p) is None else f'{fr[p]:.0%}':>9}" for p in PRIMITIVES)
        print(f"{row['primitive']:<10} {row['ended']:<9}{cells}")
    if summary.get("mocap"):
        m = summary["mocap"]
        print(f"\nMocap replay {Path(m['file']).name}: frames recognized per classifier "
              + ", ".join(f"{p} {m['frames_recognized'][p]}/{m['frames_classified'][p]}" for p in PRIMITIVES))
    print(f"\nRecordings in {summary['out']}  (view: .venv/bin/rerun {summary['out']}/demo.rrd)\n")
