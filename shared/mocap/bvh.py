"""BVH reader: any rotation channel order, 3 or 6 channels per joint, end sites, any length unit.

Written here rather than taken from PyPI: the ``bvh`` package (last release 2017) only tokenizes
and leaves the rotation math to the caller. Channel rotations compose in the listed order as
intrinsic rotations (``Zrotation Xrotation Yrotation`` -> R = Rz @ Rx @ Ry), the BVH convention.
Position channels on a joint replace its OFFSET (Bandai-Namco stores every joint that way).
Errors name the file, the line and the reason (:class:`MocapFormatError`).

Usage::

    motion = read_bvh("../shared/mocap/other/Boxing_Toes.bvh")
    motion.frame_count, motion.fps, motion.skeleton.names
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from shared.mocap.motion import MocapFormatError, Motion, Skeleton

log = logging.getLogger(__name__)
_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POS = {"xposition": 0, "yposition": 1, "zposition": 2}


class _Tokens:
    """Whitespace tokens of the HIERARCHY part, each with its line number."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        self.end_line = len(lines)
        for no, line in enumerate(lines, 1):
            if line.strip().upper().startswith("MOTION"):
                self.motion_line = no
                break
            self.items.extend((tok, no) for tok in line.split())
        else:
            self.motion_line = None
        self.pos = 0

    def error(self, reason: str, line: int | None = None) -> MocapFormatError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return MocapFormatError(self.path, line, reason)

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"unexpected end of hierarchy, expected {what}", self.motion_line or self.end_line)
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def floats(self, n: int, what: str) -> np.ndarray:
        out = []
        for _ in range(n):
            tok, line = self.next(what)
            try:
                out.append(float(tok))
            except ValueError:
                raise self.error(f"{what}: {tok!r} is not a number", line) from None
        arr = np.array(out)
        if not np.all(np.isfinite(arr)):
            raise self.error(f"{what}: non-finite value", line)
        return arr

    def peek(self) -> str:
        return self.items[self.pos][0] if self.pos < len(self.items) else ""


def read_bvh(path: str | Path, *, strict: bool = False) -> Motion:
    """Parse a BVH file into a :class:`Motion` (angles in the file are degrees, as BVH defines).

    Frame lines beyond the declared ``Frames:`` count are an error if ``strict``, otherwise
    ignored with a warning (Boxing_Toes.bvh, as distributed, carries one extra line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except OSError as exc:
        raise MocapFormatError(path, None, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MocapFormatError(path, text_line_of_byte(path, exc.start), "not a text file (invalid UTF-8)") from None
    lines = text.splitlines()
    toks = _Tokens(path, lines)
    if not toks.items or toks.items[0][0].upper() != "HIERARCHY":
        raise MocapFormatError(path, 1, "not a BVH file: it must start with HIERARCHY")
    toks.pos = 1

    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    end_sites: dict[int, np.ndarray] = {}
    channels: list[list[str]] = []  # per joint, lower-case channel names

    def parse_joint(parent: int, keyword_line: int) -> None:
        name, line = toks.next("a joint name")
        if name == "{":
            raise toks.error("joint has no name", line)
        if name in names:
            raise toks.error(f"joint name {name!r} used twice", line)
        index = len(names)
        names.append(name)
        parents.append(parent)
        toks.expect("{")
        toks.expect("OFFSET")
        offsets.append(toks.floats(3, f"OFFSET of {name}"))
        chans: list[str] = []
        if toks.peek().upper() == "CHANNELS":
            toks.next("CHANNELS")
            count_tok, cline = toks.next("a channel count")
            try:
                count = int(count_tok)
            except ValueError:
                raise toks.error(f"CHANNELS of {name}: count {count_tok!r} is not an integer", cline) from None
            for _ in range(count):
                ch, chl = toks.next(f"{count} channel names for {name}")
                low = ch.lower()
                if low not in _ROT and low not in _POS:
                    raise toks.error(f"CHANNELS of {name}: unknown channel {ch!r} (expected e.g. Zrotation, Xposition)", chl)
                if low in chans:
                    raise toks.error(f"CHANNELS of {name}: channel {ch!r} listed twice", chl)
                chans.append(low)
        elif parent < 0:
            raise toks.error(f"root {name!r} has no CHANNELS")
        channels.append(chans)
        while True:
            tok, line = toks.next(f"'}}' closing joint {name}")
            up = tok.upper()
            if up == "}":
                return
            if up == "JOINT":
                parse_joint(index, line)
            elif up == "END":
                toks.expect("Site")
                toks.expect("{")
                toks.expect("OFFSET")
                end_sites[index] = toks.floats(3, f"End Site OFFSET of {name}")
                toks.expect("}")
            else:
                raise toks.error(f"unexpected {tok!r} inside joint {name} (expected JOINT, End Site or '}}')", line)

    line = toks.expect("ROOT")
    parse_joint(-1, line)
    if toks.peek():
        tok, line = toks.next("MOTION")
        raise toks.error(f"unexpected {tok!r} after the root joint (only one ROOT is supported)", line)
    if toks.motion_line is None:
        raise MocapFormatError(path, len(lines), "truncated: no MOTION section")

    frames, frame_time, data_line = _motion_header(path, lines, toks.motion_line)
    n_channels = sum(len(c) for c in channels)
    data = _motion_data(path, lines, data_line, frames, n_channels, strict)

    skeleton = Skeleton(names, np.array(parents), np.array(offsets), end_sites)
    return _to_motion(path, skeleton, channels, data, frame_time)


def text_line_of_byte(path: Path, offset: int) -> int:
    return path.read_bytes()[:offset].count(b"\n") + 1


def _motion_header(path: Path, lines: list[str], motion_line: int) -> tuple[int, float, int]:
    """(frame count, frame time, 0-based index of the first data line)."""
    i = motion_line  # 0-based index of the line after MOTION
    values: dict[str, str] = {}
    for key in ("frames", "frame time"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise MocapFormatError(path, len(lines), f"truncated: missing '{key.title()}:' after MOTION")
        head, sep, value = lines[i].partition(":")
        if not sep or head.strip().lower() != key:
            raise MocapFormatError(path, i + 1, f"expected '{key.title()}: <value>', found {lines[i].strip()!r}")
        values[key] = value.strip()
        i += 1
    try:
        frames = int(values["frames"])
    except ValueError:
        raise MocapFormatError(path, i - 1, f"Frames: {values['frames']!r} is not an integer") from None
    try:
        frame_time = float(values["frame time"])
    except ValueError:
        raise MocapFormatError(path, i, f"Frame Time: {values['frame time']!r} is not a number") from None
    if frames < 1:
        raise MocapFormatError(path, i - 1, f"Frames: {frames} (need at least one frame)")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MocapFormatError(path, i, f"Frame Time: {frame_time} must be a positive number of seconds")
    return frames, frame_time, i


def _motion_data(path: Path, lines: list[str], start: int, frames: int, n_channels: int, strict: bool) -> np.ndarray:
    data = np.empty((frames, n_channels))
    row = 0
    for i in range(start, len(lines)):
        text = lines[i].strip()
        if not text:
            continue
        if row == frames:
            extra = sum(1 for rest in lines[i:] if rest.strip())
            if strict:
                raise MocapFormatError(path, i + 1, f"{extra} more frame lines than the {frames} declared in 'Frames:'")
            log.warning("%s:%d: ignoring %d frame lines beyond the %d declared in 'Frames:'", path, i + 1, extra, frames)
            break
        parts = text.split()
        if len(parts) != n_channels:
            if len(parts) < n_channels and not any(rest.strip() for rest in lines[i + 1:]):
                raise MocapFormatError(path, i + 1, f"truncated: frame {row} (the last line) has {len(parts)} of "
                                       f"{n_channels} values and 'Frames:' declares {frames} frames")
            raise MocapFormatError(path, i + 1, f"frame {row} has {len(parts)} values, the hierarchy declares {n_channels} channels")
        try:
            data[row] = [float(x) for x in parts]
        except ValueError:
            bad = next(x for x in parts if not _is_float(x))
            raise MocapFormatError(path, i + 1, f"frame {row}: {bad!r} is not a number") from None
        if not np.all(np.isfinite(data[row])):
            raise MocapFormatError(path, i + 1, f"frame {row}: non-finite value")
        row += 1
    if row < frames:
        raise MocapFormatError(path, len(lines), f"truncated: {row} frame lines, 'Frames:' declares {frames}")
    return data


def _is_float(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


def _to_motion(path: Path, skeleton: Skeleton, channels: list[list[str]], data: np.ndarray, frame_time: float) -> Motion:
    frames, n = data.shape[0], len(skeleton.names)
    quats = np.zeros((frames, n, 4))
    quats[..., 3] = 1.0
    translations = np.broadcast_to(skeleton.offsets, (frames, n, 3)).copy()
    has_translations = False
    col = 0
    for j, chans in enumerate(channels):
        rot_seq = "".join(_ROT[c] for c in chans if c in _ROT)
        rot_cols = [col + k for k, c in enumerate(chans) if c in _ROT]
        for k, c in enumerate(chans):
            if c in _POS:
                translations[:, j, _POS[c]] = data[:, col + k]
                if j > 0:
                    has_translations = True
        if rot_seq:
            # upper-case sequence = intrinsic rotations, i.e. R = R_c1 @ R_c2 @ R_c3
            quats[:, j] = Rotation.from_euler(rot_seq, data[:, rot_cols], degrees=True).as_quat()
        col += len(chans)
    return Motion(skeleton, frame_time, quats, translations[:, 0].copy(), str(path), 0,
                  translations if has_translations else None)
