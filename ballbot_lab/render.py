"""Offscreen rendering of fall rollouts: frames, a film strip (PNG) and a video (H.264 MP4).

Rendering backend
-----------------
MuJoCo chooses its OpenGL backend from ``MUJOCO_GL`` once, when ``mujoco`` is first imported
(``mujoco/__init__.py`` imports ``mujoco.rendering.classic.gl_context``, which reads the variable
at module level and binds ``gl_context.GLContext``; with it unset, Linux gets GLFW, which needs
an X display). Setting the variable later changes nothing by itself, and importing this module
must have no side effects, so the backend is chosen when a renderer is built (`_renderer`):

- the backend is ``MUJOCO_GL`` when that names ``egl`` or ``osmesa``, otherwise ``egl``
  (headless; Mesa's llvmpipe on a machine without a GPU, the GPU's driver where there is one);
  ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` are then set to it for the rest of the process;
- if mujoco already bound that backend (``MUJOCO_GL`` was set before mujoco's import), the
  stock `mujoco.Renderer` is used as is; otherwise ``gl_context.GLContext`` is pointed at
  ``mujoco.egl.GLContext`` (or ``mujoco.osmesa.GLContext``) for the duration of the
  `mujoco.Renderer` constructor only, which is where it is read. The renderer keeps the context
  it created, so nothing else in mujoco sees the change.

PyOpenGL fixes its platform when ``OpenGL`` is first imported, so one process renders with one
backend: the first render decides. EGL needs ``libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri``
on Debian (``scripts/setup.sh`` installs them when missing).

Camera
------
A free camera (`free_camera`) looks at the upper trunk (``torso_upper``) of each frame, from
``CAMERA_DISTANCE`` = 2.3 m and ``CAMERA_ELEVATION`` = -20 degrees (slightly from above, so a
robot lying on the floor is not seen edge-on). Its azimuth is fixed for a rollout, side-on to
the fall: perpendicular to the trunk's horizontal displacement from the first to the last frame,
so the robot falls towards the right of the image; a rollout whose trunk moves less than 5 cm
gets ``CAMERA_AZIMUTH`` = 90 degrees (camera on the robot's right, -y, looking along +y). With
MuJoCo's default 45 degree vertical field of view the view spans about 0.95 m above and below the
trunk, and 1.27 m either side at 4:3, enough for the whole 1.15 m robot upright or lying.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np

from ballbot_lab.humanoid import constants as C

CAMERA_DISTANCE = 2.3
"""Metres from the camera to the point it looks at (the upper trunk)."""
CAMERA_ELEVATION = -20.0
"""Degrees; negative looks down."""
CAMERA_AZIMUTH = 90.0
"""Degrees about z; used when the trunk barely moves (90: from the robot's right, looking along +y)."""
_MIN_FALL_DISPLACEMENT = 0.05
"""Metres of horizontal trunk travel below which the fall has no usable heading."""

SHADOW_SIZE = 2048
"""Shadow map size in texels, at most (MuJoCo's default 4096 costs ~3x the frame time on Mesa's
CPU renderer, at any image size; 2048 looks the same at 640x480)."""

SEPARATOR_PX = 4
"""Width of the separator between the frames of a film strip."""
SEPARATOR_VALUE = 255
"""Separator colour (white)."""

_BACKENDS = ("egl", "osmesa")
_DEFAULT_BACKEND = "egl"
_LOCK = threading.Lock()


class RenderError(RuntimeError):
    """Offscreen rendering is not possible in this process (missing libraries, wrong platform)."""


def gl_backend() -> str:
    """The backend rendering will use: ``MUJOCO_GL`` if it is egl or osmesa, else egl."""
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    return requested if requested in _BACKENDS else _DEFAULT_BACKEND


def _context_class(backend: str) -> type:
    """The GLContext class of `backend`, importing it now (this is what reads the libraries)."""
    os.environ["MUJOCO_GL"] = backend
    platform = os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    loaded = sys.modules.get("OpenGL.platform")
    if platform.lower() != backend or (loaded is not None and _pyopengl_platform(loaded) not in ("", backend)):
        raise RenderError(
            f"cannot render with MUJOCO_GL={backend}: PyOpenGL is set to platform "
            f"{platform!r} in this process (PYOPENGL_PLATFORM, or OpenGL imported before the first render)"
        )
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
    except Exception as err:  # ImportError, OSError, AttributeError from ctypes lookups
        raise RenderError(_missing_message(backend, err)) from err
    return GLContext


def _pyopengl_platform(module) -> str:
    plat = getattr(module, "PLATFORM", None)
    name = type(plat).__name__.lower() if plat is not None else ""
    for backend in _BACKENDS:
        if backend in name:
            return backend
    return name


def _missing_message(backend: str, err: BaseException) -> str:
    packages = "libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri" if backend == "egl" else "libosmesa6"
    return (
        f"offscreen rendering with MUJOCO_GL={backend} failed: {type(err).__name__}: {err}. "
        f"On Debian install the libraries with `apt-get install -y {packages}` (scripts/setup.sh does)."
    )


@contextlib.contextmanager
def _renderer(model: mujoco.MjModel, width: int, height: int) -> Iterator[mujoco.Renderer]:
    """A `mujoco.Renderer` on the headless backend (see the module docstring), closed on exit."""
    from mujoco.rendering.classic import gl_context

    backend = gl_backend()
    with _LOCK:
        ctx_cls = _context_class(backend)
        saved = getattr(gl_context, "GLContext", None)
        gl_context.GLContext = ctx_cls
        try:
            renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as err:
            raise RenderError(_missing_message(backend, err)) from err
        finally:
            gl_context.GLContext = saved
    try:
        yield renderer
    finally:
        renderer.close()


def _render_model(model: mujoco.MjModel, width: int, height: int) -> mujoco.MjModel:
    """A copy of `model` with an offscreen buffer of at least width x height and the shadow map
    capped at `SHADOW_SIZE` (the caller's model is left untouched)."""
    model = copy.copy(model)
    vis = model.vis
    vis.global_.offwidth = max(vis.global_.offwidth, width)
    vis.global_.offheight = max(vis.global_.offheight, height)
    vis.quality.shadowsize = min(vis.quality.shadowsize, SHADOW_SIZE)
    return model


def _trunk_positions(model: mujoco.MjModel, qpos: np.ndarray, body: str | int = C.TRUNK_BODY) -> np.ndarray:
    """(T, 3) world position of the centre of mass of the trunk body (name or id; default the
    humanoid's upper trunk) for each row of `qpos` (kinematics only)."""
    data = mujoco.MjData(model)
    trunk = model.body(body).id
    out = np.empty((len(qpos), 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[t] = data.xipos[trunk]  # its centre of mass: a tall trunk stays in frame
    return out


def side_azimuth(trunk_xyz: np.ndarray) -> float:
    """Degrees: the azimuth that sees the trunk's horizontal travel from the side, moving right."""
    d = trunk_xyz[-1, :2] - trunk_xyz[0, :2]
    if float(np.hypot(*d)) < _MIN_FALL_DISPLACEMENT:
        return CAMERA_AZIMUTH
    # A free camera at azimuth a looks along (cos a, sin a); its image right is (sin a, -cos a),
    # which equals the fall heading h when a = h + 90.
    return (math.degrees(math.atan2(d[1], d[0])) + 90.0) % 360.0


def free_camera(lookat: np.ndarray, azimuth: float) -> mujoco.MjvCamera:
    """The free camera of this module, looking at `lookat` from `azimuth` degrees."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance = CAMERA_DISTANCE
    cam.azimuth = azimuth
    cam.elevation = CAMERA_ELEVATION
    return cam


def render_frames(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    *,
    width: int = 640,
    height: int = 480,
    camera: str | None = None,
    trunk_body: str | int = C.TRUNK_BODY,
) -> np.ndarray:
    """(T, height, width, 3) uint8 images of the states `qpos` (T, nq).

    `camera` names a camera of the model; None uses the tracking side camera of the module
    docstring, following `trunk_body`. Each state is set with `mj_forward`, so sites, contacts and tendons are current.
    Rendering uses a copy of `model` (`_render_model`), so any image size works.
    """
    qpos = np.atleast_2d(np.asarray(qpos, dtype=float))
    if qpos.shape[1] != model.nq:
        raise ValueError(f"qpos has {qpos.shape[1]} columns, the model has nq = {model.nq}")
    if camera is None:
        trunk = _trunk_positions(model, qpos, trunk_body)
        azimuth = side_azimuth(trunk)
    model = _render_model(model, width, height)
    frames = np.empty((len(qpos), height, width, 3), dtype=np.uint8)
    data = mujoco.MjData(model)
    with _renderer(model, width, height) as renderer:
        for t, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            cam = camera if camera is not None else free_camera(trunk[t], azimuth)
            renderer.update_scene(data, camera=cam)
            renderer.render(out=frames[t])
    return frames


def film_strip(frames: np.ndarray, n: int = 8) -> np.ndarray:
    """n evenly spaced frames (first and last included) side by side, `SEPARATOR_PX` apart.

    Width: k * W + (k - 1) * SEPARATOR_PX with k = min(n, T).
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or len(frames) == 0:
        raise ValueError(f"need frames of shape (T, H, W, C) with T >= 1, got {frames.shape}")
    k = max(1, min(n, len(frames)))
    picks = np.unique(np.round(np.linspace(0, len(frames) - 1, k)).astype(int))
    _, h, _, c = frames.shape
    sep = np.full((h, SEPARATOR_PX, c), SEPARATOR_VALUE, dtype=frames.dtype)
    parts: list[np.ndarray] = []
    for i, idx in enumerate(picks):
        if i:
            parts.append(sep)
        parts.append(frames[idx])
    return np.concatenate(parts, axis=1)


def write_png(image: np.ndarray, path: Path | str) -> Path:
    """Write an (H, W, 3) uint8 image as PNG; returns the path."""
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.asarray(image, dtype=np.uint8), extension=".png")
    return path


def write_mp4(frames: np.ndarray, path: Path | str, fps: float) -> Path:
    """Write (T, H, W, 3) uint8 frames as an H.264 (yuv420p) MP4; returns the path.

    Uses the ffmpeg binary shipped in the imageio-ffmpeg wheel. yuv420p needs even sizes, so an
    odd height or width is padded by one edge row or column.
    """
    import imageio.v2 as imageio

    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or len(frames) == 0:
        raise ValueError(f"need frames of shape (T, H, W, 3) with T >= 1, got {frames.shape}")
    _, h, w, _ = frames.shape
    pad = ((0, 0), (0, h % 2), (0, w % 2), (0, 0))
    if h % 2 or w % 2:
        frames = np.pad(frames, pad, mode="edge")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio.get_writer(
        path,
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        pixelformat="yuv420p",
        macro_block_size=1,
        ffmpeg_log_level="error",
        output_params=["-movflags", "+faststart"],
    )
    try:
        for frame in frames:
            writer.append_data(frame)
    finally:
        writer.close()
    return path


def render_rollout(
    model: mujoco.MjModel, qpos: np.ndarray, out: Path | str, fps: float, trunk_body: str | int = C.TRUNK_BODY
) -> tuple[Path, Path]:
    """Render `qpos` and write the video `out` (.mp4) and its film strip `out.with_suffix('.png')`."""
    out = Path(out)
    frames = render_frames(model, qpos, trunk_body=trunk_body)
    video = write_mp4(frames, out, fps)
    strip = write_png(film_strip(frames), out.with_suffix(".png"))
    return video, strip
