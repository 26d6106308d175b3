"""Acclaim ASF (skeleton) and AMC (motion) reader: units, axis, dof order, degrees or radians.

Per the Acclaim spec, a bone's rotation in its parent's world-aligned frame is
``L = C · M · C⁻¹`` where ``C`` is the bone's ``axis`` rotation (fixed-axis Euler angles in the
axis order, e.g. ``XYZ`` -> Rz·Ry·Rx) and ``M`` the AMC dof rotations applied in the ``dof``
order. At rest (M = I) every frame is world-aligned and bones point along their ``direction``,
which for CMU is a T-pose. Bones become joints of :class:`Skeleton` (a joint sits where its
parent bone ends), so the result is the same :class:`Motion` a BVH file gives.

Usage::

    skeleton = read_asf("02.asf")
    motion = read_amc("02_05.amc", skeleton, fps=120)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from shared.mocap.motion import MocapFormatError, Motion, Skeleton

CMU_FPS = 120.0
INCH_M = 0.0254
_ROT_DOFS = ("rx", "ry", "rz")
_ALL_DOFS = ("rx", "ry", "rz", "tx", "ty", "tz", "l")


@dataclass
class AsfBone:
    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray  # degrees or radians, as the file's angle unit
    axis_order: str
    dofs: list[str] = field(default_factory=list)
    line: int = 0


@dataclass
class AsfSkeleton:
    """An ASF file: bones, hierarchy, root settings and units."""

    path: str
    bones: dict[str, AsfBone]
    children: dict[str, list[str]]
    root_order: list[str]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    angle_unit: str  # "deg" or "rad"
    length_scale: float  # the ASF ':units length' factor

    @property
    def length_unit_m(self) -> float:
        """Metres per file length unit (CMU: lengths are inches × length factor)."""
        return INCH_M / self.length_scale

    def joint_order(self) -> list[str]:
        """``root`` then every bone, parents before children (depth first as the hierarchy lists them)."""
        order, stack = [], ["root"]
        while stack:
            name = stack.pop()
            order.append(name)
            stack.extend(reversed(self.children.get(name, [])))
        return order


def _fail(path: str | Path, line: int | None, reason: str) -> MocapFormatError:
    return MocapFormatError(path, line, reason)


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8", errors="strict").splitlines()
    except OSError as exc:
        raise _fail(path, None, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise _fail(path, None, "not a text file (invalid UTF-8)") from None


def _floats(path: Path, line: int, parts: list[str], n: int, what: str) -> np.ndarray:
    if len(parts) < n:
        raise _fail(path, line, f"{what}: expected {n} numbers, found {len(parts)}")
    try:
        arr = np.array([float(x) for x in parts[:n]])
    except ValueError:
        raise _fail(path, line, f"{what}: {' '.join(parts[:n])!r} is not " + ("a number" if n == 1 else f"{n} numbers")) from None
    if not np.all(np.isfinite(arr)):
        raise _fail(path, line, f"{what}: non-finite value")
    return arr


def read_asf(path: str | Path) -> AsfSkeleton:
    """Parse an ASF skeleton file."""
    path = Path(path)
    lines = _read_lines(path)
    section = ""
    angle_unit, length_scale = "deg", 1.0
    root_order = ["tx", "ty", "tz", "rx", "ry", "rz"]
    root_axis, root_pos, root_ori = "XYZ", np.zeros(3), np.zeros(3)
    bones: dict[str, AsfBone] = {}
    children: dict[str, list[str]] = {}
    bone: AsfBone | None = None
    in_limits = False
    seen_hierarchy = hierarchy_closed = False
    for no, raw in enumerate(lines, 1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        key = parts[0].lower()
        if key.startswith(":"):
            if bone is not None:
                raise _fail(path, no, f"bone {bone.name!r} (line {bone.line}) has no 'end'")
            section = key[1:]
            if section == "hierarchy":
                seen_hierarchy = True
            continue
        if section == "units":
            if key == "angle":
                if len(parts) < 2 or parts[1].lower() not in ("deg", "rad"):
                    raise _fail(path, no, f"units angle must be deg or rad, found {text!r}")
                angle_unit = parts[1].lower()
            elif key == "length":
                length_scale = float(_floats(path, no, parts[1:], 1, "units length")[0])
                if length_scale <= 0:
                    raise _fail(path, no, "units length must be positive")
        elif section == "root":
            if key == "order":
                root_order = [p.lower() for p in parts[1:]]
                bad = [p for p in root_order if p not in _ALL_DOFS[:6]]
                if bad or len(set(root_order)) != len(root_order):
                    raise _fail(path, no, f"root order {parts[1:]} must list TX TY TZ RX RY RZ (each once)")
            elif key == "axis":
                root_axis = _axis_order(path, no, parts[1] if len(parts) > 1 else "")
            elif key == "position":
                root_pos = _floats(path, no, parts[1:], 3, "root position")
            elif key == "orientation":
                root_ori = _floats(path, no, parts[1:], 3, "root orientation")
        elif section == "bonedata":
            if key == "begin":
                bone = AsfBone("", np.zeros(3), 0.0, np.zeros(3), "XYZ", line=no)
                in_limits = False
            elif bone is None:
                raise _fail(path, no, f"{parts[0]!r} outside a bone's begin/end")
            elif key == "end":
                if not bone.name:
                    raise _fail(path, no, f"bone starting at line {bone.line} has no name")
                if bone.name in bones or bone.name == "root":
                    raise _fail(path, no, f"bone name {bone.name!r} used twice")
                bones[bone.name] = bone
                bone = None
            elif key == "name":
                bone.name = parts[1] if len(parts) > 1 else ""
            elif key == "direction":
                bone.direction = _floats(path, no, parts[1:], 3, f"direction of {bone.name}")
                norm = np.linalg.norm(bone.direction)
                if norm < 1e-9:
                    raise _fail(path, no, f"direction of {bone.name} is the zero vector")
                bone.direction = bone.direction / norm
            elif key == "length":
                bone.length = float(_floats(path, no, parts[1:], 1, f"length of {bone.name}")[0])
                if bone.length < 0:
                    raise _fail(path, no, f"length of {bone.name} is negative")
            elif key == "axis":
                bone.axis = _floats(path, no, parts[1:], 3, f"axis of {bone.name}")
                bone.axis_order = _axis_order(path, no, parts[4] if len(parts) > 4 else "")
            elif key == "dof":
                bone.dofs = [p.lower() for p in parts[1:]]
                bad = [p for p in bone.dofs if p not in _ALL_DOFS]
                if bad or len(set(bone.dofs)) != len(bone.dofs):
                    raise _fail(path, no, f"dof of {bone.name}: {parts[1:]} (allowed rx ry rz tx ty tz l, each once)")
            elif key == "limits" or (in_limits and text.startswith("(")):
                in_limits = True
            elif key not in ("id", "bodymass", "cofmass"):
                raise _fail(path, no, f"unknown bone field {parts[0]!r} in bone {bone.name or '?'}")
        elif section == "hierarchy":
            if key == "begin":
                continue
            if key == "end":
                hierarchy_closed = True
                continue
            parent = parts[0]
            if parent != "root" and parent not in bones:
                raise _fail(path, no, f"hierarchy names unknown bone {parent!r}")
            for child in parts[1:]:
                if child not in bones:
                    raise _fail(path, no, f"hierarchy names unknown bone {child!r}")
                children.setdefault(parent, []).append(child)
    if bone is not None:
        raise _fail(path, len(lines), f"truncated: bone {bone.name or '?'} (line {bone.line}) has no 'end'")
    if not bones:
        raise _fail(path, len(lines), "no :bonedata bones (not an ASF file, or truncated)")
    if not seen_hierarchy or not hierarchy_closed:
        raise _fail(path, len(lines), "truncated: no complete :hierarchy section (begin ... end)")
    skel = AsfSkeleton(str(path), bones, children, root_order, root_axis, root_pos, root_ori, angle_unit, length_scale)
    order = skel.joint_order()
    if len(order) != len(set(order)):
        raise _fail(path, None, "hierarchy lists a bone under two parents")
    missing = sorted(set(bones) - set(order))
    if missing:
        raise _fail(path, None, f"bones not reachable from root in :hierarchy: {', '.join(missing)}")
    return skel


def _axis_order(path: Path, line: int, order: str) -> str:
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise _fail(path, line, f"axis order {order!r} must be a permutation of XYZ")
    return order


def _fixed_axis(values: np.ndarray, order: str, degrees: bool) -> Rotation:
    """Acclaim Euler angles: rotations about fixed axes, the first listed applied first."""
    return Rotation.from_euler(order.lower(), values, degrees=degrees)


def read_amc(path: str | Path, asf: AsfSkeleton, fps: float = CMU_FPS) -> Motion:
    """Parse an AMC motion for an ASF skeleton; AMC has no rate, so ``fps`` gives it (CMU: 120)."""
    path = Path(path)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    lines = _read_lines(path)
    order = asf.joint_order()
    index = {name: i for i, name in enumerate(order)}
    dofs = {"root": asf.root_order, **{n: b.dofs for n, b in asf.bones.items()}}
    degrees = asf.angle_unit == "deg"
    values: list[dict[str, list[float]]] = []
    lines_of: list[dict[str, int]] = []
    numbers: list[int] = []
    frame_line = 0
    for no, raw in enumerate(lines, 1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        if text.startswith(":"):
            tag = text[1:].split()[0].upper()
            if tag == "DEGREES":
                degrees = True
            elif tag == "RADIANS":
                degrees = False
            continue
        parts = text.split()
        if len(parts) == 1 and parts[0].isdigit():
            if values:
                _check_complete(path, frame_line, numbers[-1], values[-1], dofs)
            number = int(parts[0])
            if numbers and number != numbers[-1] + 1:
                raise _fail(path, no, f"frame {number} follows frame {numbers[-1]} (frames must be consecutive)")
            numbers.append(number)
            values.append({})
            lines_of.append({})
            frame_line = no
            continue
        if not values:
            raise _fail(path, no, f"data {parts[0]!r} before the first frame number")
        name = parts[0]
        if name not in dofs:
            raise _fail(path, no, f"frame {numbers[-1]}: bone {name!r} is not in the skeleton {asf.path}")
        if name in values[-1]:
            raise _fail(path, no, f"frame {numbers[-1]}: bone {name!r} given twice")
        expected = len(dofs[name])
        if len(parts) - 1 != expected:
            raise _fail(path, no, f"frame {numbers[-1]}: bone {name!r} has {len(parts) - 1} values, its dof list {dofs[name]} needs {expected}")
        try:  # plain floats here, finiteness checked per bone block below (this loop is the hot one)
            values[-1][name] = [float(x) for x in parts[1:]]
        except ValueError:
            _floats(path, no, parts[1:], expected, f"frame {numbers[-1]} {name}")  # raises, naming the value
        lines_of[-1][name] = no
    if not values:
        raise _fail(path, len(lines), "no frames (truncated or not an AMC file)")
    _check_complete(path, frame_line, numbers[-1], values[-1], dofs)

    frames, n = len(values), len(order)
    quats = np.zeros((frames, n, 4))
    quats[..., 3] = 1.0
    root_pos = np.zeros((frames, 3))
    for name in order:
        names = dofs[name]
        if not names:
            continue
        block = np.array([fr[name] for fr in values])  # (F, len(dofs))
        bad = np.flatnonzero(~np.isfinite(block).all(axis=1))
        if bad.size:
            raise _fail(path, lines_of[bad[0]][name], f"frame {numbers[bad[0]]} {name}: non-finite value")
        rot_cols = [k for k, d in enumerate(names) if d in _ROT_DOFS]
        if name == "root":
            for k, d in enumerate(names):
                if d in ("tx", "ty", "tz"):
                    root_pos[:, "xyz".index(d[1])] = block[:, k]
            c = _fixed_axis(asf.root_orientation, asf.root_axis, asf.angle_unit == "deg")
        else:
            bone = asf.bones[name]
            c = _fixed_axis(bone.axis, bone.axis_order, asf.angle_unit == "deg")
        if not rot_cols:
            continue
        seq = "".join(names[k][1] for k in rot_cols)
        m = Rotation.from_euler(seq, block[:, rot_cols], degrees=degrees)
        quats[:, index[name]] = (c * m * c.inv()).as_quat()

    parents = np.array([-1] + [index[_parent_of(asf, nm)] for nm in order[1:]])
    offsets = np.zeros((n, 3))
    end_sites: dict[int, np.ndarray] = {}
    for j, name in enumerate(order):
        if j == 0:
            offsets[j] = asf.root_position
            continue
        parent = _parent_of(asf, name)
        if parent != "root":
            pb = asf.bones[parent]
            offsets[j] = pb.direction * pb.length
        if not asf.children.get(name):
            b = asf.bones[name]
            end_sites[j] = b.direction * b.length
    skeleton = Skeleton(order, parents, offsets, end_sites)
    return Motion(skeleton, 1.0 / fps, quats, root_pos, str(path), numbers[0], None, asf.length_unit_m)


def _parent_of(asf: AsfSkeleton, name: str) -> str:
    for parent, kids in asf.children.items():
        if name in kids:
            return parent
    raise KeyError(name)


def _check_complete(path: Path, line: int, number: int, frame: dict[str, list[float]], dofs: dict[str, list[str]]) -> None:
    missing = [n for n, d in dofs.items() if d and n not in frame]
    if missing:
        raise _fail(path, line, f"frame {number} is missing bones: {', '.join(missing)} (truncated?)")


def find_asf(amc: str | Path) -> Path:
    """The ASF beside a CMU AMC file: ``02_05.amc`` -> ``02.asf`` (else the only .asf in the folder)."""
    amc = Path(amc)
    candidate = amc.with_name(amc.stem.split("_")[0] + ".asf")
    if candidate.exists():
        return candidate
    found = sorted(amc.parent.glob("*.asf"))
    if len(found) == 1:
        return found[0]
    raise FileNotFoundError(f"{amc}: no skeleton {candidate.name} beside it; pass the .asf file explicitly")
