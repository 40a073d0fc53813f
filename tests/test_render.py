"""Offscreen rendering of a short free fall: frames, film strip, MP4.

Rendering must work wherever the suite runs (scripts/setup.sh installs the EGL libraries), so a
backend that cannot start is a failure, never a skip.
"""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from ballbot_lab import render
from ballbot_lab.falls.freefall_job import initial_states
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid.model import load_fall_model

W, H, T = 160, 120, 10
FALL_S = 1.6


@pytest.fixture(scope="module")
def fall():
    """(model, qpos (T, nq)): T evenly spaced states of one free fall, plain MjData stepping."""
    spec = FreeFallSpec(episodes=1)
    fm = load_fall_model(spec.physics)
    model = fm.model
    qpos0, qvel0, ctrl0 = initial_states(spec, range(1))
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos0[0], qvel0[0], ctrl0[0]
    steps = int(round(FALL_S / model.opt.timestep))
    keep = set(np.linspace(0, steps, T).round().astype(int).tolist())
    states = []
    for i in range(steps + 1):
        if i in keep:
            states.append(data.qpos.copy())
        mujoco.mj_step(model, data)
    assert len(states) == T
    return model, np.array(states)


def _render(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except render.RenderError as err:
        pytest.fail(f"offscreen rendering is not available here (run scripts/setup.sh): {err}")


@pytest.fixture(scope="module")
def frames(fall):
    model, qpos = fall
    return _render(render.render_frames, model, qpos, width=W, height=H)


def test_frames_show_the_fall(fall, frames):
    model, qpos = fall
    assert frames.shape == (T, H, W, 3) and frames.dtype == np.uint8
    for f in frames:
        assert f.astype(float).var() > 10.0, "a blank frame"
    # The robot stood at the start and lies at the end: a good share of the pixels changed.
    changed = np.abs(frames[0].astype(int) - frames[-1].astype(int)).max(axis=2) > 30
    assert changed.mean() > 0.01, f"first and last frame nearly identical ({changed.mean():.4f} changed)"
    # The trunk did fall (the states are a fall, so the pictures above are of one).
    trunk = render._trunk_positions(model, qpos)
    assert trunk[0, 2] > 0.5 and trunk[-1, 2] < 0.3


def test_film_strip_width(frames, tmp_path):
    strip = render.film_strip(frames, n=8)
    assert strip.shape == (H, 8 * W + 7 * render.SEPARATOR_PX, 3)
    assert (strip[:, W : W + render.SEPARATOR_PX] == render.SEPARATOR_VALUE).all()
    assert np.array_equal(strip[:, :W], frames[0]) and np.array_equal(strip[:, -W:], frames[-1])
    assert render.film_strip(frames[:3], n=8).shape[1] == 3 * W + 2 * render.SEPARATOR_PX
    path = render.write_png(strip, tmp_path / "strip.png")
    import imageio.v3 as iio

    assert np.array_equal(iio.imread(path), strip)


def test_mp4_decodes_to_the_same_frames(frames, tmp_path):
    import imageio.v2 as imageio

    path = render.write_mp4(frames, tmp_path / "fall.mp4", fps=10)
    assert path.is_file() and path.stat().st_size > 2000
    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        assert reader.get_meta_data()["codec"] == "h264"
        decoded = np.array([f for f in reader])
    finally:
        reader.close()
    assert decoded.shape == frames.shape
    # Lossy, but the same pictures.
    assert np.abs(decoded.astype(float) - frames.astype(float)).mean() < 8.0


def test_render_rollout_writes_both_files(fall, tmp_path):
    model, qpos = fall
    video, strip = _render(render.render_rollout, model, qpos[::3], tmp_path / "roll.mp4", fps=5)
    assert video == tmp_path / "roll.mp4" and strip == tmp_path / "roll.png"
    assert video.stat().st_size > 2000 and strip.stat().st_size > 2000


def test_side_azimuth_sees_the_fall_from_the_side():
    still = np.zeros((2, 3))
    assert render.side_azimuth(still) == render.CAMERA_AZIMUTH
    to_plus_x = np.array([[0, 0, 0.6], [0.6, 0, 0.2]])
    assert render.side_azimuth(to_plus_x) == pytest.approx(90.0)
    to_plus_y = np.array([[0, 0, 0.6], [0, 0.6, 0.2]])
    assert render.side_azimuth(to_plus_y) == pytest.approx(180.0)


def test_import_sets_no_backend():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    code = (
        "import os, ballbot_lab.render; "
        "assert 'MUJOCO_GL' not in os.environ; assert 'PYOPENGL_PLATFORM' not in os.environ"
    )
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=60)
