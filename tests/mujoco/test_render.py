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


def test_walk_renders_to_png_frames_and_a_gif(tmp_path) -> None:
    env = dict(os.environ, MUJOCO_GL="egl")
    r = subprocess.run([sys.executable, "-m", "sim.render", "walk", "--out", str(tmp_path),
                        "--seconds", "2"], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    pngs = sorted(tmp_path.glob("frame_*.png"))
    assert len(pngs) == 10  # 20 ticks, every 2nd captured
    first = np.asarray(Image.open(pngs[0]).convert("RGB")).astype(int)
    last = np.asarray(Image.open(pngs[-1]).convert("RGB")).astype(int)
    assert np.abs(first - last).mean() > 0.5  # the legs moved between the frames
    gif = Image.open(tmp_path / "walk.gif")
    assert gif.n_frames == 10
