"""Settings of ``ares record`` (flags, ``ARES_*`` env, ``--config FILE.toml``)."""

from __future__ import annotations

import ipaddress
import time
from pathlib import Path
from dataclasses import dataclass, field

import zenoh

from shared import keys
from shared.config import ConfigError, ServiceConfig
from shared.recording.mcap_sink import COMPRESSION


def _h(text: str, **extra) -> dict:
    return {"help": text, **extra}


@dataclass
class RecorderConfig(ServiceConfig):
    """Record everything on the bus into an MCAP file and, if asked, into Rerun.

    MCAP: one topic per key; joint states as ROS 2 sensor_msgs/msg/JointState, the robot's (and
    each mocap figure's) pose as Foxglove FrameTransforms with a SceneUpdate of its shapes, every
    other message as JSON with its JSON Schema, so Foxglove, ROS 2 tools and `rerun mcap` open it.
    Rerun: the robot in 3D, recognition lanes and joint plots (an .rrd file, a viewer you started,
    or a gRPC server for viewers to connect to). SIGTERM or Ctrl-C finishes both files; a killed
    recorder loses at most the last chunk (`ares recover` repairs the file). See docs/recorder.md.

    examples:
      ares record                                   # recordings/ares-<UTC time>.mcap
      ares record --mcap run.mcap --rrd run.rrd
      ares record --mcap '' --rerun-serve           # live only: rerun rerun+http://127.0.0.1:9876/proxy
      ares record --keys 'robot/**' 'recognition/**'   # with the per-primitive results
    """

    mcap: str = field(default="recordings/ares-{time}.mcap",
                      metadata=_h("MCAP file to write ({time} = UTC start time; '' = no MCAP)", metavar="FILE"))
    keys: list[str] = field(default_factory=lambda: list(keys.RECORDER_DEFAULT_KEYS),
                            metadata=_h(
        "key expressions to record (default: every key of the system but the classifiers' per-primitive results, "
        "which the batches on recognition/*/* carry; 'recognition/**' records those too, and makes the "
        "classifiers publish them)", metavar="KEY"))
    liveliness: bool = field(default=True, metadata=_h("also record liveliness tokens (service/**) appearing and leaving"))
    chunk_bytes: int = field(default=1 << 20, metadata=_h("close an MCAP chunk at this many uncompressed bytes"))
    chunk_seconds: float = field(default=1.0, metadata=_h("close an MCAP chunk after this many seconds (a crash loses at most one chunk)"))
    rotate_bytes: int = field(default=0, metadata=_h("start a new MCAP file after this many bytes (0 = never)"))
    rotate_seconds: float = field(default=0.0, metadata=_h("start a new MCAP file after this many seconds (0 = never)"))
    compression: str = field(default="zstd", metadata=_h("MCAP chunk compression", choices=sorted(COMPRESSION)))
    queue_capacity: int = field(default=10_000, metadata=_h(
        "samples buffered per subscription before Zenoh back-pressures (memory bound: ~1 s at the rated 10,000/s)"))
    mcap_queue: int = field(default=10_000, metadata=_h(
        "records waiting for the MCAP writer beyond which no more samples are taken (memory bound; back-pressure)"))
    rrd: str | None = field(default=None, metadata=_h("Rerun .rrd file to write ({time} = UTC start time)", metavar="FILE"))
    rerun_connect: str | None = field(default=None, metadata=_h("stream to a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy", metavar="URL"))
    rerun_serve: bool = field(default=False, metadata=_h("serve the Rerun stream over gRPC for viewers to connect"))
    rerun_bind: str = field(default="127.0.0.1", metadata=_h("address --rerun-serve binds to (loopback by default)"))
    rerun_allow_remote: bool = field(default=False, metadata=_h(
        "let --rerun-bind be an address other hosts reach (the Rerun server has no authentication)"))
    rerun_port: int = field(default=9876, metadata=_h("port of --rerun-serve"))
    rerun_robot_hz: float = field(default=30.0, metadata=_h("max rate of 3D robot poses per stream in Rerun (0 = every frame)"))
    rerun_threshold: float | None = field(default=0.5, metadata=_h(
        "decision threshold drawn in the probability plots (the classifiers' --threshold; '' = none)", metavar="P"))
    rerun_queue: int = field(default=20_000, metadata=_h("messages waiting for Rerun before newer ones are dropped (MCAP never drops)"))
    foxglove: bool = field(default=True, metadata=_h(
        "write each figure's pose (foxglove.FrameTransforms) and shapes (foxglove.SceneUpdate) for Foxglove's 3D panel"))
    foxglove_hz: float = field(default=30.0, metadata=_h("max rate of those poses per stream, per second (0 = every frame)"))
    foxglove_streams: int = field(default=8, metadata=_h(
        "most streams given a Foxglove figure (a pose costs ~1 ms); more streams: joint states only, counted foxglove_skipped"))
    robot_model: str = field(default="models/robots/ares.xml", metadata=_h(
        "MuJoCo model posed from joint_states (Rerun, Foxglove)", metavar="FILE"))
    primitives: str = field(default="models/primitives", metadata=_h("primitive files whose joints get time-series plots"))
    plot_dofs: list[str] = field(default_factory=list, metadata=_h("extra DOFs to plot (default: the primitives' DOFs)", metavar="DOF"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.keys:
            raise ConfigError("keys: give at least one key expression to record")
        for key in self.keys:
            try:
                zenoh.KeyExpr(key)
            except zenoh.ZError as exc:
                raise ConfigError(f"keys: {key!r} is not a Zenoh key expression ({exc})") from None
        if self.compression not in COMPRESSION:
            raise ConfigError(f"compression must be one of {', '.join(sorted(COMPRESSION))}, got {self.compression!r}")
        if self.chunk_bytes < 1024:
            raise ConfigError("chunk_bytes must be ≥ 1024")
        if self.chunk_seconds <= 0:
            raise ConfigError("chunk_seconds must be > 0")
        if self.rotate_bytes < 0 or self.rotate_seconds < 0:
            raise ConfigError("rotate_bytes and rotate_seconds must be ≥ 0")
        if self.queue_capacity < 1 or self.rerun_queue < 1 or self.mcap_queue < 1:
            raise ConfigError("queue_capacity, mcap_queue and rerun_queue must be ≥ 1")
        if self.rerun_serve and not self.rerun_allow_remote and not is_loopback_address(self.rerun_bind):
            raise ConfigError(f"rerun_bind {self.rerun_bind!r} is reachable from other hosts and the Rerun server has "
                              "no authentication: bind 127.0.0.1 (view it through an SSH tunnel) or pass "
                              "--rerun-allow-remote to accept that")
        if not 0 < self.rerun_port < 65536:
            raise ConfigError(f"rerun_port must be a TCP port, got {self.rerun_port}")
        if self.foxglove_streams < 0:
            raise ConfigError("foxglove_streams must be ≥ 0")
        if self.rerun_robot_hz < 0 or self.foxglove_hz < 0:
            raise ConfigError("rerun_robot_hz and foxglove_hz must be ≥ 0")
        if not (self.mcap or self.rrd or self.rerun_connect or self.rerun_serve):
            raise ConfigError("nothing to record into: give --mcap, --rrd, --rerun-connect or --rerun-serve")

    @property
    def rerun_enabled(self) -> bool:
        return bool(self.rrd or self.rerun_connect or self.rerun_serve)


def is_loopback_address(address: str) -> bool:
    """Whether ``address`` (an IP literal or ``localhost``) is loopback; names and 0.0.0.0 are not."""
    if address == "localhost":
        return True
    try:
        return ipaddress.ip_address(address.strip("[]")).is_loopback
    except ValueError:
        return False


def expand(path: str, started: float) -> str:
    """Fill ``{time}`` with the UTC start time, e.g. ``20261214T190102Z``; a file that exists already
    (a recorder restarted within the second, or a fixed name) is never overwritten: ``-r1``, ``-r2``, …
    go before the suffix."""
    out = Path(path.replace("{time}", time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(started))))
    n = 0
    candidate = out
    while candidate.exists():
        n += 1
        candidate = out.with_name(f"{out.stem}-r{n}{out.suffix}")
    return str(candidate)
