"""``ares replay``: a mocap file (BVH or ASF/AMC), or a recorded joint stream (MCAP), on the bus as Ares joint states.

Reads the file, retargets the chosen frames to Ares's 132 DOF (``shared.mocap``; the skeleton map
is found from the joint names unless ``--skeleton`` names one), logs the retarget quality, then
publishes ``mocap/{stream}/joint_states`` (binary JointState: stamp = source time in s, ``source``
= file name, ``frame`` = the file's frame number) at the file's frame rate × ``--rate``. An ``.mcap`` file the recorder wrote is replayed from its
``--topic`` (default ``robot/ares/joint_states``: the robot's own performances as a second stream),
as recorded (no retargeting; stamps from its first frame, ``frame`` = the recorded seq). Frame i
is due at ``t0 + i·dt/rate`` from one absolute start, so timing does not drift. Progress is
logged; SIGTERM stops it cleanly (exit 0); without ``--loop`` it exits 0 after the last frame.

Run: ``ares replay ../shared/mocap/cmu/asfamc/02_05.amc --stream cmu --rate 1 [--loop] [--start 100 --end 400]``
· ``ares replay recordings/run.mcap --stream ares_copy``
"""

from __future__ import annotations

import logging
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared import ares, keys
from shared.codec import JOINT_FRAME_ENCODING, JointState, LayoutAnnouncer, encode_joint_state
from shared.config import ConfigError, ServiceConfig, load_config
from shared.mocap import MocapFormatError, read_motion
from shared.mocap.retarget import Retargeted, Retargeter
from shared.mocap.skeletons import SkeletonMapError, resolve_map
from shared.recording.joint_streams import read_joint_states
from shared.service import Service, setup_logging

log = logging.getLogger("ares.replayer")


@dataclass
class ReplayConfig(ServiceConfig):
    """Replay human motion capture (BVH, or ASF/AMC) as Ares joint states.

    Retargets each frame to Ares's 132 DOF and publishes it on mocap/{stream}/joint_states at the
    file's frame rate times --rate, so the classifiers judge a person's movement like the
    robot's. Exits 0 after the last frame (unless --loop).

    examples:
      ares replay ../shared/mocap/cmu/asfamc/02_05.amc --stream cmu
      ares replay punch.bvh --stream human --rate 0.5 --start 100 --end 400
    """

    file: str | None = field(default=None, metadata={"help": "mocap file (.bvh, or .amc with its .asf beside it), "
                                                              "or a recording (.mcap)", "positional": True})
    topic: str = field(default="robot/ares/joint_states", metadata={"help": "joint-state topic to replay from an .mcap"})
    stream: str | None = field(default=None, metadata={"help": "stream name in mocap/{stream}/joint_states (default: file stem)"})
    rate: float = field(default=1.0, metadata={"help": "playback speed factor (2 = twice as fast)"})
    loop: bool = field(default=False, metadata={"help": "start again after the last frame"})
    start: int | None = field(default=None, metadata={"help": "first frame number to play (file numbering; default first)"})
    end: int | None = field(default=None, metadata={"help": "last frame number to play, inclusive (default last)"})
    skeleton: str | None = field(default=None, metadata={"help": "skeleton map name or path (default: found from joint names)"})
    asf: str | None = field(default=None, metadata={"help": "ASF skeleton for an AMC file (default: NN.asf beside it)"})
    fps: float | None = field(default=None, metadata={"help": "source frame rate override (AMC has none: 120)"})
    resample_hz: float | None = field(default=None, metadata={"help": "resample the retargeted motion to this rate"})
    names_every: int = field(default=100, metadata={"help": "send joint names inline every N frames"})
    wait_subscriber_s: float = field(default=5.0, metadata={
        "help": "wait up to this long for a subscriber before the first frame (0 = start at once)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.file:
            raise ConfigError("a mocap FILE is required")
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ConfigError(f"rate must be > 0, got {self.rate}")
        if self.start is not None and self.end is not None and self.end < self.start:
            raise ConfigError(f"end ({self.end}) is before start ({self.start})")
        for name in ("fps", "resample_hz"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0, got {value}")
        if self.names_every < 1 or self.wait_subscriber_s < 0:
            raise ConfigError("names_every must be ≥ 1 and wait_subscriber_s ≥ 0")
        stream = self.stream or re.sub(r"[^A-Za-z0-9_.\-]", "_", Path(self.file).stem)
        try:
            self.stream = keys.chunk(stream, "stream name")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None


def load_clip(cfg: ReplayConfig) -> Retargeted:
    """Read, cut to [start, end] and retarget the file (raises MocapFormatError / SkeletonMapError / ValueError)."""
    if Path(cfg.file).suffix == ".mcap":
        return load_recording(cfg)
    motion = read_motion(cfg.file, asf=cfg.asf, fps=cfg.fps)
    first, last = motion.first_frame, motion.first_frame + motion.frame_count - 1
    start = first if cfg.start is None else cfg.start
    end = last if cfg.end is None else cfg.end
    if not (first <= start <= end <= last):
        raise ValueError(f"{cfg.file}: frames {start}..{end} outside the file's {first}..{last}")
    return Retargeter()(motion, resolve_map(cfg.skeleton, motion), rate_hz=cfg.resample_hz,
                        start=start - first, end=end - first + 1)


def load_recording(cfg: ReplayConfig) -> Retargeted:
    """A recorded joint stream as a clip: frames numbered by their recorded seq, cut to [start, end]
    (raises RecordingError, a ValueError)."""
    times, q, seqs = read_joint_states(cfg.file, cfg.topic)
    keep = np.ones(len(seqs), dtype=bool)
    if cfg.start is not None:
        keep &= seqs >= cfg.start
    if cfg.end is not None:
        keep &= seqs <= cfg.end
    if keep.sum() < 2:
        raise ValueError(f"{cfg.file}: fewer than 2 frames of {cfg.topic} with seq in [{cfg.start}, {cfg.end}]")
    times, q, seqs = times[keep], q[keep], seqs[keep]
    steps = np.diff(times)
    if np.any(steps <= 0):
        raise ValueError(f"{cfg.file}: {cfg.topic} stamps do not increase (seq {int(seqs[1:][steps <= 0][0])})")
    return Retargeted(q=q, times=times - times[0], frames=seqs, fps=float(1.0 / np.median(steps)),
                      source=Path(cfg.file).name, map_name="recorded", clamped=np.zeros(len(seqs), dtype=bool))


class Replayer(Service):
    name = "replayer"

    def __init__(self, config: ReplayConfig, clip: Retargeted) -> None:
        super().__init__(config)
        self.cfg = config
        self.clip = clip
        self.key = keys.mocap_joint_states(config.stream)
        self.source = Path(config.file).name
        self.dt = 1.0 / (clip.fps * config.rate)  # wall seconds between frames
        self.announce = LayoutAnnouncer(every=config.names_every)
        self.index = 0  # frames published so far (over all loops)
        self.t0: float | None = None
        self._pub = None
        self._wait_until = 0.0
        self._next_progress = 0.0

    def start(self) -> None:
        self._pub = self.session.declare_publisher(self.key, encoding=JOINT_FRAME_ENCODING)
        self._wait_until = time.monotonic() + self.cfg.wait_subscriber_s
        self.gauges["frames_in_clip"] = float(self.clip.frame_count)
        log.info("replaying %s (%d frames at %.4g fps x %.3g) on %s", self.source, self.clip.frame_count,
                 self.clip.fps, self.cfg.rate, self.key)

    def step(self) -> float:
        now = time.monotonic()
        if self.t0 is None:
            if not self._pub.matching_status.matching and now < self._wait_until:
                return 0.01
            self.t0 = now
            self._next_progress = now + 1.0
        n = self.clip.frame_count
        while True:
            due = self.t0 + self.index * self.dt
            if due > now:
                break
            if self.index >= n and not self.cfg.loop:
                log.info("done: %d frames of %s published", self.index, self.source)
                self.stop()
                return 0.0
            k = self.index % n
            state = JointState(ares.DOF_NAMES, self.clip.q[k], stamp=float(self.clip.times[k]), seq=self.index,
                               stream=self.cfg.stream, source=self.source, frame=int(self.clip.frames[k]))
            self._pub.put(encode_joint_state(state, names_inline=self.announce(ares.LAYOUT_ID)))
            self.index += 1
            self.counters["frames_published"] += 1
        if now >= self._next_progress:
            self._next_progress = now + 1.0
            k = self.index % n if self.index else 0
            lag_ms = (now - (self.t0 + (self.index - 1) * self.dt)) * 1e3 if self.index else 0.0
            self.gauges["progress"] = (self.index % n) / n if self.cfg.loop else min(1.0, self.index / n)
            log.info("frame %d (%d/%d, %.0f%%, loop %d)", int(self.clip.frames[k - 1 if k else 0]), k or n, n,
                     100 * (k or n) / n, self.index // n if self.index else 0)
            self.gauges["last_lag_ms"] = lag_ms
        return max(0.0, min(self.t0 + self.index * self.dt - time.monotonic(), 0.05))


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(ReplayConfig, argv, prog="ares replay")
    setup_logging(cfg.log_level)
    # reading and retargeting take a few seconds: a SIGTERM meanwhile still ends with exit 0
    stopped = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stopped.set())
    try:
        clip = load_clip(cfg)
    except (MocapFormatError, SkeletonMapError, ValueError, FileNotFoundError) as exc:
        log.error("cannot replay: %s", exc)
        print(f"ares replay: {exc}", file=sys.stderr)
        return 2
    if stopped.is_set():
        log.info("stopped before the first frame")
        return 0
    q = clip.quality
    if q is not None:
        log.info("retargeted with map %s: limb-direction error median %.2f° (p90 %.2f°), %.1f%% frames clamped",
                 clip.map_name, q.median_deg, q.p90_deg, 100 * clip.clamp_rate)
    return Replayer(cfg, clip).run()
