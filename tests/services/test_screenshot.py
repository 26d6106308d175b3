"""``ares screenshot``: a real headless Rerun viewer draws a recording made by the recorder's logger
and saves it. Needs a Vulkan driver (Mesa's lavapipe on a machine without a GPU); skipped, with
the reason, where there is none."""

from __future__ import annotations

import glob
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from services.screenshot import ScreenshotConfig, screenshot
from shared import ares
from shared.codec import JointState, encode_joint_state
from shared.config import ConfigError
from shared.recording.rerun_log import RerunLogger, open_recording
from shared.recording.topics import Decoder

MODEL = Path(__file__).resolve().parents[2] / "models" / "robots" / "ares.xml"
NO_VULKAN = not glob.glob("/usr/share/vulkan/icd.d/*.json")


@pytest.mark.skipif(NO_VULKAN, reason="no Vulkan driver for the headless viewer (apt-get install mesa-vulkan-drivers)")
def test_a_recording_becomes_a_picture_of_the_robot(tmp_path):
    rrd = tmp_path / "robot.rrd"
    rec = open_recording(rrd=str(rrd))
    logger = RerunLogger(rec, primitives={"jab": ["l_shoulder_x", "l_elbow_z"]}, robot_model=MODEL, robot_hz=0)
    rec.send_blueprint(logger.blueprint())
    dec, now = Decoder(), time.time_ns()
    for i in range(50):
        pos = np.zeros(ares.DOF_COUNT)
        pos[ares.DOF_NAMES.index("l_elbow_z")] = 0.03 * i
        payload = encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=0.02 * i, seq=i, stream="ares"))
        logger.log(dec.decode("robot/ares/joint_states", payload, now), now + i * 20_000_000)
    logger.flush(force=True)
    rec.flush()
    rec.disconnect()

    png = screenshot(ScreenshotConfig(recording=str(rrd), out=str(tmp_path / "shot.png"), size="800x500",
                                      settle_s=2.0))
    image = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert image.shape[1] >= 800 and image.shape[0] >= 500, image.shape  # logical points (× the scale factor)
    scene = image[image.shape[0] // 10: image.shape[0] * 6 // 10, : image.shape[1] // 2]  # the 3D view
    # the robot's light grey body on the dark background: ~4 % of the view here, ~0.4 % (text and
    # grid) when no robot is drawn
    assert (scene > 100).mean() > 0.015, "the 3D view shows no robot"


def test_a_missing_recording_is_one_clear_error():
    with pytest.raises(ConfigError, match="no such recording"):
        ScreenshotConfig(recording="/nonexistent/run.rrd")
