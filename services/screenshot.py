"""``ares screenshot RECORDING.rrd``: a PNG of a Rerun recording, as the viewer shows it with the
recording's own blueprint, made by a headless Rerun viewer (no window, no display needed).

The viewer renders with whatever Vulkan driver the machine has; on a machine without a GPU that is
Mesa's software rasterizer lavapipe (Debian: ``apt-get install mesa-vulkan-drivers``). The viewer
runs as a child process listening on 127.0.0.1 only, and is stopped when the picture is saved.

Run: ``ares screenshot recordings/demo-*/demo.rrd --out docs/images/rerun-demo.png --at 60``
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import ConfigError, load_config


@dataclass
class ScreenshotConfig:
    """Save a picture of a Rerun recording as the viewer shows it, from a headless viewer.

    The viewer opens the recording with its own blueprint (the recorder's layout), moves the time
    cursor to --at seconds after the start of --timeline (default: the end) and saves the whole
    window as a PNG. Needs a Vulkan driver: on a machine without a GPU, Mesa's lavapipe
    (apt-get install mesa-vulkan-drivers).

    examples:
      ares screenshot recordings/demo-20261215T220355Z/demo.rrd
      ares screenshot demo.rrd --out docs/images/rerun-demo.png --at 58.5 --size 1600x1000
    """

    recording: str = field(metadata={"help": "the .rrd file", "positional": True, "metavar": "RECORDING.rrd"})
    out: str | None = field(default=None, metadata={"help": "PNG to write (default: the recording's name with .png)",
                                                    "metavar": "FILE.png"})
    timeline: str = field(default="wall_time", metadata={"help": "timeline to put the time cursor on"})
    at: float | None = field(default=None, metadata={"help": "seconds after the timeline's start (default: its end)",
                                                     "metavar": "S"})
    size: str = field(default="1600x1000", metadata={"help": "window size in logical points, WIDTHxHEIGHT"})
    settle_s: float = field(default=3.0, metadata={"help": "how long to let the viewer draw before the picture"})
    timeout_s: float = field(default=60.0, metadata={"help": "give up when the viewer is not ready after this long"})

    def __post_init__(self) -> None:
        if not Path(self.recording).is_file():
            raise ConfigError(f"{self.recording}: no such recording")
        width, _, height = self.size.partition("x")
        if not (width.isdigit() and height.isdigit()):
            raise ConfigError(f"size must look like 1600x1000, got {self.size!r}")
        if self.settle_s < 0 or self.timeout_s <= 0:
            raise ConfigError("settle_s must be ≥ 0 and timeout_s > 0")


class ScreenshotError(RuntimeError):
    """The viewer could not be started, open the recording or save the picture (the message says why)."""


def viewer_binary() -> Path:
    """The Rerun viewer that ships with rerun-sdk (the same version as the recording's writer)."""
    import rerun_cli

    return Path(rerun_cli.__file__).resolve().parent / "rerun"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(cfg: ScreenshotConfig) -> Path:
    from rerun.experimental import ViewerClient

    out = Path(cfg.out) if cfg.out else Path(cfg.recording).with_suffix(".png")
    out.parent.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    viewer = subprocess.Popen([str(viewer_binary()), "--headless", "--bind", "127.0.0.1", "--port", str(port),
                               "--hide-welcome-screen", "--window-size", cfg.size],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        client = _connect(ViewerClient, f"rerun+http://127.0.0.1:{port}/proxy", viewer, cfg.timeout_s)
        client.open(str(Path(cfg.recording).resolve()))
        timeline = _wait_for_timeline(client, cfg.timeline, viewer, cfg.timeout_s)
        start, end = timeline.start, timeline.end
        when = end if cfg.at is None else min(end, start + int(cfg.at * 1e9))
        kind = {"timestamp": "timestamp", "duration": "duration"}.get(timeline.time_type, "sequence")
        value = when / 1e9 if kind != "sequence" else int(when)
        client.set_time(cfg.timeline, **{kind: value}, play_state="paused")
        time.sleep(cfg.settle_s)  # let the viewer fetch and draw what the cursor now shows
        client.save_screenshot(str(out.resolve()))
    finally:
        if viewer.poll() is None:
            viewer.terminate()
            try:
                viewer.wait(10)
            except subprocess.TimeoutExpired:
                viewer.kill()
                viewer.wait()
    if not out.is_file():
        raise ScreenshotError(f"the viewer did not write {out}")
    return out


def _connect(client_cls, url: str, viewer: subprocess.Popen, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while True:
        if viewer.poll() is not None:
            raise ScreenshotError(f"the Rerun viewer exited with {viewer.returncode}: {_tail(viewer)}")
        try:
            client = client_cls.connect(url)
            client.get_state()
            return client
        except Exception as exc:  # not listening yet
            if time.monotonic() > deadline:
                raise ScreenshotError(f"the Rerun viewer did not answer on {url} within {timeout_s:g} s: {exc}") from None
            time.sleep(0.2)


def _wait_for_timeline(client, name: str, viewer: subprocess.Popen, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    while time.monotonic() < deadline:
        if viewer.poll() is not None:
            raise ScreenshotError(f"the Rerun viewer exited with {viewer.returncode}: {_tail(viewer)}")
        state = client.get_state()
        for recording in state.recordings:
            seen = [t.name for t in recording.timelines]
            match = next((t for t in recording.timelines if t.name == name and t.end is not None), None)
            if match is not None and not state.loading:
                return match
        time.sleep(0.2)
    raise ScreenshotError(f"no timeline {name!r} in the recording after {timeout_s:g} s (timelines: {', '.join(seen) or 'none'})")


def _tail(proc: subprocess.Popen) -> str:
    err = proc.stderr.read() if proc.stderr else ""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    hint = (" (no Vulkan driver: on a machine without a GPU install Mesa's lavapipe, "
            "apt-get install mesa-vulkan-drivers)") if "adapter" in err.lower() else ""
    return ("\n".join(lines[-5:]) or "no output") + hint


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(ScreenshotConfig, argv, prog="ares screenshot")
    try:
        out = screenshot(cfg)
    except ScreenshotError as exc:
        print(f"ares screenshot: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0
