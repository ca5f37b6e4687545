"""Offscreen rendering (MUJOCO_GL=egl) of the MuJoCo SILO6: a real image of the robot."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]


def test_standing_png_shows_the_robot(tmp_path) -> None:
    out = tmp_path / "standing.png"
    env = dict(os.environ, MUJOCO_GL="egl")
    r = subprocess.run([sys.executable, "-m", "sim.render", "standing", "--out", str(out),],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert img.shape == (540, 960, 3)
    # The body (blue, rgba 0.25 0.35 0.55) and the legs (orange) are in the picture, near the
    # centre where the camera looks.
    centre = img[135:405, 240:720]
    blue = (centre[..., 2] > centre[..., 0] + 40) & (centre[..., 2] > 100)
    orange = (centre[..., 0] > 180) & (centre[..., 1] > 100) & (centre[..., 2] < 80)
    assert blue.mean() > 0.05
    assert orange.mean() > 0.01
