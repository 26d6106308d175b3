"""BVH and ASF/AMC readers on the real data of ../shared/mocap (counts as its README states) and on
corrupted copies written to tmp_path. Missing data fails with one line (``tests.conftest.mocap_path``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared.mocap import MocapFormatError, read_amc, read_asf, read_bvh, read_motion
from tests.conftest import mocap_path

BANDAI = "bandai-namco-1"
BOXING = "other/Boxing_Toes.bvh"


def _bvh_channels(path: Path) -> list[list[str]]:
    return [line.split()[2:] for line in path.read_text().splitlines() if line.strip().startswith("CHANNELS")]


def test_bandai_namco_every_file_parses_as_the_readme_states():
    bandai = mocap_path(BANDAI)
    files = sorted(bandai.glob("*.bvh"))
    assert len(files) == 174
    for f in files[::12] + sorted(bandai.glob("*_punch_*.bvh")):
        m = read_bvh(f)
        assert len(m.skeleton.names) == 22, f
        assert m.fps == pytest.approx(30.0, rel=1e-4)
        assert m.frame_count > 10
        assert m.local_translations is not None  # 6 channels on every joint
    chans = _bvh_channels(files[0])
    assert all(c == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"] for c in chans)


def test_cmu_bvh_conversion_counts():
    m = read_bvh(mocap_path("cmu/bvh/01_01.bvh"))
    assert len(m.skeleton.names) == 31
    assert m.frame_count == 2752
    assert m.fps == pytest.approx(120.0, rel=1e-4)
    chans = _bvh_channels(mocap_path("cmu/bvh/01_01.bvh"))
    assert chans[0] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
    assert all(c == ["Zrotation", "Yrotation", "Xrotation"] for c in chans[1:])
    assert len(m.skeleton.end_sites) == 7  # two toes, head, two fingers, two thumbs
    assert m.skeleton.names[m.skeleton.parents[m.skeleton.index("LeftForeArm")]] == "LeftArm"


def test_boxing_toes_counts():
    boxing = mocap_path(BOXING)
    m = read_bvh(boxing)
    assert (len(m.skeleton.names), m.frame_count) == (21, 3069)
    assert m.fps == pytest.approx(100.0)
    assert all(c == ["Zrotation", "Xrotation", "Yrotation"] for c in _bvh_channels(boxing)[1:])
    with pytest.raises(MocapFormatError, match=r"Boxing_Toes.bvh:3199: 1 more frame lines than the 3069"):
        read_bvh(boxing, strict=True)


def test_cmu_asf_amc_counts_and_units():
    asf = read_asf(mocap_path("cmu/asfamc/02.asf"))
    assert asf.angle_unit == "deg" and asf.length_scale == pytest.approx(0.45)
    assert asf.root_order == ["tx", "ty", "tz", "rx", "ry", "rz"]
    m = read_amc(mocap_path("cmu/asfamc/02_05.amc"), asf)
    assert len(m.skeleton.names) == 31 and m.first_frame == 1
    assert m.frame_count == 1854 and m.fps == 120.0
    assert read_motion(mocap_path("cmu/asfamc/09_06.amc")).frame_count == 141


def test_asf_amc_and_its_bvh_conversion_agree_on_every_bone_direction():
    """Two independent readers, two formats, one recording: bones must point the same way."""
    amc = read_motion(mocap_path("cmu/asfamc/01_01.amc"))
    bvh = read_bvh(mocap_path("cmu/bvh/01_01.bvh"))
    assert bvh.frame_count == amc.frame_count + 1  # frame 0 of the BVH is an added rest pose
    pa = amc.joint_positions(root=False)
    pb = bvh.joint_positions(root=False)[1:]
    pairs = [("lfemur", "ltibia", "LeftUpLeg", "LeftLeg"), ("rtibia", "rfoot", "RightLeg", "RightFoot"),
             ("lhumerus", "lradius", "LeftArm", "LeftForeArm"), ("rradius", "rwrist", "RightForeArm", "RightHand"),
             ("upperback", "thorax", "Spine", "Spine1")]
    for a0, a1, b0, b1 in pairs:
        da = pa[:, amc.skeleton.index(a1)] - pa[:, amc.skeleton.index(a0)]
        db = pb[:, bvh.skeleton.index(b1)] - pb[:, bvh.skeleton.index(b0)]
        cos = (da * db).sum(1) / np.linalg.norm(da, axis=1) / np.linalg.norm(db, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.01, a0


HEADER = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {root}
  JOINT Arm
  {{
    OFFSET 1 0 0
    CHANNELS {n} {arm}
    End Site
    {{
      OFFSET 2 0 0
    }}
  }}
}}
MOTION
Frames: 2
Frame Time: 0.04
"""


def _write_bvh(tmp: Path, name: str, root: str, arm: str, rows: list[list[float]]) -> Path:
    n = len(arm.split())
    text = HEADER.format(root=root, arm=arm, n=n) + "".join(" ".join(map(str, r)) + "\n" for r in rows)
    path = tmp / name
    path.write_text(text)
    return path


def test_bvh_channel_order_composes_intrinsically(tmp_path):
    angles = np.array([[30.0, -20.0, 45.0], [-60.0, 10.0, 5.0]])  # per frame, about z, x, y
    zxy = _write_bvh(tmp_path, "zxy.bvh", "Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation",
                     [[0, 0, 0, *a, *a] for a in angles])
    m = read_bvh(zxy)
    expected = Rotation.from_euler("ZXY", angles, degrees=True)  # R = Rz @ Rx @ Ry
    got = Rotation.from_quat(m.local_quats[:, 1])
    assert np.allclose((got * expected.inv()).magnitude(), 0, atol=1e-9)
    # The same rotations written in another channel order (Y X Z) give the same pose
    yxz_angles = expected.as_euler("YXZ", degrees=True)
    yxz = _write_bvh(tmp_path, "yxz.bvh", "Yrotation Xrotation Zrotation", "Yrotation Xrotation Zrotation",
                     [[0, 0, 0, *a, *a] for a in yxz_angles])
    assert np.allclose(read_bvh(yxz).joint_positions(), m.joint_positions(), atol=1e-9)
    # Arm tip = root rotation then arm rotation applied to the offsets
    tip = m.joint_positions()[:, 1] + Rotation.from_quat(m.local_quats[:, 0]).apply(
        Rotation.from_quat(m.local_quats[:, 1]).apply([2, 0, 0]))
    assert tip.shape == (2, 3) and np.all(np.isfinite(tip))


def test_bvh_six_channel_joint_positions_replace_the_offset(tmp_path):
    path = _write_bvh(tmp_path, "six.bvh", "Zrotation Xrotation Yrotation",
                      "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                      [[5, 6, 7, 0, 0, 0, 3, 0, 0, 0, 0, 90], [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0]])
    m = read_bvh(path)
    pos = m.joint_positions()
    assert np.allclose(pos[0, 1], [8, 6, 7]) and np.allclose(pos[1, 1], [1, 0, 0])
    assert np.allclose(Rotation.from_quat(m.local_quats[0, 1]).apply([2, 0, 0]), [0, 0, -2], atol=1e-12)


CORRUPTIONS = [
    # (description, edit of the file text, expected message fragment)
    ("truncated motion", lambda t: t[: len(t) * 2 // 3], r"truncated: frame \d+ \(the last line\) has \d+ of 132 values"),
    ("missing frames", lambda t: t[: t.rindex("\n", 0, len(t) - 2) + 1], r"truncated: 223 frame lines, 'Frames:' declares 224"),
    ("bad number", lambda t: t.replace("-5.13535", "-5.1x535", 1), r":135: frame 0: '-5.1x535' is not a number"),
    ("unknown channel", lambda t: t.replace("Zrotation", "Qrotation", 1), r":5: CHANNELS of joint_Root: unknown channel 'Qrotation'"),
    ("missing brace", lambda t: t.replace("JOINT Spine\n    {", "JOINT Spine\n", 1), r"expected '\{', found 'OFFSET'"),
    ("hierarchy cut", lambda t: t[:900], r"truncated: no MOTION section|unexpected end of hierarchy"),
    ("short frame", lambda t: t.replace("-22.8224 \n", "\n", 1), r"has 131 values, the hierarchy declares 132 channels"),
]


@pytest.mark.parametrize("what,edit,message", CORRUPTIONS, ids=[c[0] for c in CORRUPTIONS])
def test_corrupted_bvh_fails_naming_file_line_and_reason(tmp_path, what, edit, message):
    text = mocap_path(f"{BANDAI}/dataset-1_punch_normal_001.bvh").read_text()
    bad = tmp_path / "punch_corrupt.bvh"
    bad.write_text(edit(text))
    with pytest.raises(MocapFormatError, match=message) as info:
        read_bvh(bad)
    assert str(bad) in str(info.value) and info.value.line is not None


def test_corrupted_asf_and_amc_fail_clearly(tmp_path):
    asf_text = mocap_path("cmu/asfamc/02.asf").read_text()
    amc_text = mocap_path("cmu/asfamc/02_05.amc").read_text()
    (tmp_path / "cut.asf").write_text(asf_text[: asf_text.index(":hierarchy")])
    with pytest.raises(MocapFormatError, match=r"cut.asf:\d+: truncated: no complete :hierarchy"):
        read_asf(tmp_path / "cut.asf")
    (tmp_path / "axis.asf").write_text(asf_text.replace("axis 0 0 20  XYZ", "axis 0 0 20  XYY", 1))
    with pytest.raises(MocapFormatError, match=r"axis.asf:\d+: axis order 'XYY' must be a permutation of XYZ"):
        read_asf(tmp_path / "axis.asf")
    asf = read_asf(mocap_path("cmu/asfamc/02.asf"))
    lines = amc_text.splitlines()
    wrong = list(lines)
    idx = next(i for i, l in enumerate(lines) if l.startswith("rradius"))
    wrong[idx] = "rradius 32.4455 7.0"
    (tmp_path / "count.amc").write_text("\n".join(wrong))
    with pytest.raises(MocapFormatError, match=rf"count.amc:{idx + 1}: frame 1: bone 'rradius' has 2 values, its dof list \['rx'\] needs 1"):
        read_amc(tmp_path / "count.amc", asf)
    (tmp_path / "cut.amc").write_text("\n".join(lines[: idx + 1]))
    with pytest.raises(MocapFormatError, match=r"cut.amc:4: frame 1 is missing bones: .*rwrist.* \(truncated\?\)"):
        read_amc(tmp_path / "cut.amc", asf)
    (tmp_path / "nan.amc").write_text(amc_text.replace("rradius 32.4455", "rradius nan", 1))
    with pytest.raises(MocapFormatError, match=rf"nan.amc:{idx + 1}: frame 1 rradius: non-finite value"):
        read_amc(tmp_path / "nan.amc", asf)
    (tmp_path / "word.amc").write_text(amc_text.replace("rradius 32.4455", "rradius 32.44x55", 1))
    with pytest.raises(MocapFormatError, match=rf"word.amc:{idx + 1}: frame 1 rradius: '32.44x55' is not a number"):
        read_amc(tmp_path / "word.amc", asf)
    (tmp_path / "bone.amc").write_text(amc_text.replace("rwrist", "rwirst", 1))
    with pytest.raises(MocapFormatError, match=r"bone.amc:\d+: frame 1: bone 'rwirst' is not in the skeleton"):
        read_amc(tmp_path / "bone.amc", asf)


def test_asf_radians_and_dof_order(tmp_path):
    """Angles in radians read the same as degrees; dof order sets the rotation composition."""
    asf = (tmp_path / "s.asf")
    body = """:units
  angle {unit}
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     name arm
     direction 1 0 0
     length 2
     axis 0 0 {axis} XYZ
    dof {dofs}
  end
:hierarchy
  begin
    root arm
  end
"""
    asf.write_text(body.format(unit="deg", axis=90, dofs="rx ry rz"))
    (tmp_path / "s.amc").write_text(":DEGREES\n1\nroot 0 0 0 0 0 0\narm 10 20 30\n")
    deg = read_amc(tmp_path / "s.amc", read_asf(asf))
    asf.write_text(body.format(unit="rad", axis=np.pi / 2, dofs="rx ry rz"))
    r = np.radians([10, 20, 30])
    (tmp_path / "s.amc").write_text(f":RADIANS\n1\nroot 0 0 0 0 0 0\narm {r[0]} {r[1]} {r[2]}\n")
    rad = read_amc(tmp_path / "s.amc", read_asf(asf))
    assert np.allclose(deg.local_quats, rad.local_quats)
    c = Rotation.from_euler("z", 90, degrees=True)
    m = Rotation.from_euler("xyz", [10, 20, 30], degrees=True)  # fixed axes: Rz·Ry·Rx
    assert np.allclose(Rotation.from_quat(deg.local_quats[0, 1]).as_matrix(), (c * m * c.inv()).as_matrix())
    asf.write_text(body.format(unit="deg", axis=90, dofs="rz ry rx"))
    (tmp_path / "s.amc").write_text("1\nroot 0 0 0 0 0 0\narm 30 20 10\n")
    zyx = read_amc(tmp_path / "s.amc", read_asf(asf))
    m2 = Rotation.from_euler("zyx", [30, 20, 10], degrees=True)  # z applied first: Rx·Ry·Rz
    assert np.allclose(Rotation.from_quat(zyx.local_quats[0, 1]).as_matrix(), (c * m2 * c.inv()).as_matrix())
    assert not np.allclose(zyx.local_quats, deg.local_quats)
