"""``fpilco render``: logged episodes to images and videos with MuJoCo's offscreen renderer.

Each state ``x_0 .. x_T`` is set into the model (``qpos = [x_c, theta]``, ``qvel = [xdot_c,
thetadot]``, the slider and hinge joints of ``models/cartpole.xml``) and shot by the named camera.
Where the log has belief channels, a semi-transparent cyan pole at the belief mean and a flat
ellipse at its tip (the 2-sigma contour of :func:`harness.viewing.geometry.tip_covariance`) are
added to the scene as extra geoms after ``update_scene``. Rendering is headless: ``harness`` sets
``MUJOCO_GL`` (egl, else osmesa) before MuJoCo is imported.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import imageio.v2 as imageio_v2
import imageio.v3 as imageio
import mujoco
import numpy as np
from fpilco_models import model_path

from harness.records.episode import Episode
from harness.records.logs import read_episodes
from harness.viewing.geometry import pole_geometry, pole_length_of, tip_covariance

VIDEO_FPS = 30
VIDEO_SUFFIXES = (".mp4", ".gif")
BELIEF_POLE_RGBA = (0.15, 0.85, 0.95, 0.55)
BELIEF_ELLIPSE_RGBA = (0.15, 0.85, 0.95, 0.3)
BELIEF_POLE_RADIUS = 0.009
BELIEF_TIP_RADIUS = 0.022
BELIEF_ELLIPSE_THICKNESS = 0.002
BELIEF_N_SIGMA = 2.0
# The model's pole is drawn at y = -0.05 (between the cart and the camera at y < 0); the belief
# overlay sits slightly nearer the camera so it is never hidden behind the true pole.
BELIEF_POLE_Y = -0.065
BELIEF_ELLIPSE_Y = -0.075
# MuJoCo's default 4096^2 shadow map triples the time of a frame under software GL (llvmpipe);
# at video sizes 1024^2 looks the same.
SHADOW_MAP_SIZE = 1024
TRACKING_CAMERA = "track"
TRACKING_DISTANCE = 0.9
TRACKING_ELEVATION = -8.0


def model_for(episode: Episode) -> mujoco.MjModel:
    """The MuJoCo model the episode was simulated with (its logged MJCF, else the shipped one)."""
    if episode.mjcf:
        return mujoco.MjModel.from_xml_string(episode.mjcf)
    return mujoco.MjModel.from_xml_path(str(model_path()))


def _joint_address(model: mujoco.MjModel, name: str) -> tuple[int, int]:
    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if joint_id < 0:
        raise ValueError(f"the cartpole model has no joint named {name!r}")
    return int(model.jnt_qposadr[joint_id]), int(model.jnt_dofadr[joint_id])


def set_latent_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Put ``state`` (4,) ``[x_c, theta, xdot_c, thetadot]`` into ``data`` and run mj_forward."""
    joint_values = (("slider", state[0], state[2]), ("hinge", state[1], state[3]))
    for joint, position, velocity in joint_values:
        qpos_address, dof_address = _joint_address(model, joint)
        data.qpos[qpos_address] = position
        data.qvel[dof_address] = velocity
    mujoco.mj_forward(model, data)


@contextmanager
def offscreen_renderer(
    model: mujoco.MjModel, width: int, height: int
) -> Iterator[mujoco.Renderer]:
    """A ``mujoco.Renderer`` of ``width`` x ``height`` pixels, closed on exit.

    Raises:
        RuntimeError: no OpenGL context could be made (neither EGL nor OSMesa works).
    """
    model.vis.quality.shadowsize = min(int(model.vis.quality.shadowsize), SHADOW_MAP_SIZE)
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as error:
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        raise RuntimeError(
            f"cannot create an offscreen OpenGL context (MUJOCO_GL={backend}: "
            f"{type(error).__name__}: {error}). Rendering needs EGL or OSMesa: install libegl1 "
            "(GPU or Mesa EGL) or libosmesa6, and set MUJOCO_GL=egl or MUJOCO_GL=osmesa."
        ) from error
    try:
        yield renderer
    finally:
        renderer.close()


def _add_scene_geom(
    scene: mujoco.MjvScene,
    geom_type: mujoco.mjtGeom,
    size: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    rgba: tuple[float, float, float, float],
) -> mujoco.MjvGeom | None:
    if scene.ngeom >= scene.maxgeom:
        return None
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(
        geom, geom_type, np.asarray(size, np.float64), np.asarray(position, np.float64),
        np.asarray(rotation, np.float64).reshape(9), np.asarray(rgba, np.float32),
    )
    scene.ngeom += 1
    return geom


def add_belief_overlay(
    scene: mujoco.MjvScene, belief_mean: np.ndarray, belief_cov: np.ndarray, l: float
) -> None:
    """Add the belief-mean pole (capsule), its tip (sphere) and the tip's 2-sigma ellipse.

    Args:
        scene: the scene after ``update_scene``; geoms are appended while ``maxgeom`` allows.
        belief_mean: ``(4,)`` filter mean state.
        belief_cov: ``(4, 4)`` filter covariance.
        l: pole length (m).
    """
    cart, tip = pole_geometry(belief_mean, l)
    pivot = np.array([cart[0], BELIEF_POLE_Y, cart[1]])
    tip_3d = np.array([tip[0], BELIEF_POLE_Y, tip[1]])
    pole = _add_scene_geom(scene, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                           np.eye(3), BELIEF_POLE_RGBA)
    if pole is not None:
        mujoco.mjv_connector(pole, mujoco.mjtGeom.mjGEOM_CAPSULE, BELIEF_POLE_RADIUS, pivot, tip_3d)
    _add_scene_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, BELIEF_TIP_RADIUS), tip_3d,
                    np.eye(3), BELIEF_POLE_RGBA)

    eigenvalues, eigenvectors = np.linalg.eigh(tip_covariance(belief_mean, belief_cov, l))
    radii = BELIEF_N_SIGMA * np.sqrt(np.clip(eigenvalues, 0.0, None))
    first_axis = eigenvectors[:, 0]
    second_axis = np.array([-first_axis[1], first_axis[0]])
    # Columns: the ellipsoid's local x, y, z axes in the world; (x, z) plane axes, y thin.
    rotation = np.array([
        [first_axis[0], 0.0, second_axis[0]],
        [0.0, 1.0, 0.0],
        [first_axis[1], 0.0, second_axis[1]],
    ])
    size = np.array([max(radii[0], 1e-4), BELIEF_ELLIPSE_THICKNESS, max(radii[1], 1e-4)])
    _add_scene_geom(scene, mujoco.mjtGeom.mjGEOM_ELLIPSOID, size,
                    np.array([tip[0], BELIEF_ELLIPSE_Y, tip[1]]), rotation, BELIEF_ELLIPSE_RGBA)


def tracking_camera(cart_x: float) -> mujoco.MjvCamera:
    """A free camera a close distance in front of the cart, looking at the pole's centre."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (cart_x, 0.0, 0.05)
    camera.distance = TRACKING_DISTANCE
    camera.azimuth = 90.0
    camera.elevation = TRACKING_ELEVATION
    return camera


def render_steps(
    episode: Episode,
    steps: Sequence[int],
    width: int = 480,
    height: int = 360,
    camera: str = "fixed",
) -> np.ndarray:
    """Render the given steps of an episode, ``(len(steps), height, width, 3)`` uint8 RGB.

    ``camera`` names a camera of the model (``"fixed"``: the whole rail) or is ``"track"``: a
    close-up free camera that follows the cart.
    """
    model = model_for(episode)
    data = mujoco.MjData(model)
    l = pole_length_of(episode)
    frames = np.empty((len(steps), height, width, 3), dtype=np.uint8)
    with offscreen_renderer(model, width, height) as renderer:
        for index, step in enumerate(steps):
            state = np.asarray(episode.latent_state[step])
            set_latent_state(model, data, state)
            view = tracking_camera(float(state[0])) if camera == TRACKING_CAMERA else camera
            renderer.update_scene(data, camera=view)
            if episode.has_belief:
                add_belief_overlay(renderer.scene, np.asarray(episode.belief_mean[step]),
                                   np.asarray(episode.belief_cov[step]), l)
            frames[index] = renderer.render()
    return frames


def render_episode(
    episode: Episode, width: int = 480, height: int = 360, camera: str = "fixed"
) -> np.ndarray:
    """Render every state of an episode, ``(T + 1, height, width, 3)`` uint8 RGB."""
    return render_steps(episode, range(episode.num_states), width, height, camera)


def render_strip(
    episode: Episode,
    steps: Sequence[int],
    width: int = 240,
    height: int = 180,
    camera: str = "fixed",
    gap: int = 4,
) -> np.ndarray:
    """Frames of the given steps side by side, ``(height, n * width + (n - 1) * gap, 3)`` uint8.

    The frames are separated by white columns ``gap`` pixels wide.
    """
    if len(steps) == 0:
        raise ValueError("render_strip needs at least one step")
    for step in steps:
        if not -episode.num_states <= step < episode.num_states:
            raise ValueError(f"step {step} is outside the episode's states 0 .. "
                             f"{episode.num_steps}")
    frames = render_steps(episode, steps, width, height, camera)
    strip = np.full((height, len(steps) * width + (len(steps) - 1) * gap, 3), 255, np.uint8)
    for index, frame in enumerate(frames):
        start = index * (width + gap)
        strip[:, start : start + width] = frame
    return strip


def save_png(image: np.ndarray, path: Path | str) -> Path:
    """Write an ``(H, W, 3)`` uint8 image as PNG (optimised) and return the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"save_png writes .png files, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, np.asarray(image, dtype=np.uint8), extension=".png", optimize=True)
    return path


def write_video(frames: np.ndarray, out: Path | str, fps: int = VIDEO_FPS) -> Path:
    """Write ``(T, H, W, 3)`` uint8 frames as ``.mp4`` (H.264 via imageio-ffmpeg) or ``.gif``.

    Raises:
        ValueError: ``out`` has another suffix.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"cannot write {out}: the video must end in one of {VIDEO_SUFFIXES}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".mp4":
        # macro_block_size=2: H.264 in yuv420p needs even sizes, not multiples of 16.
        with imageio_v2.get_writer(out, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                   pixelformat="yuv420p", macro_block_size=2) as writer:
            for frame in frames:
                writer.append_data(frame)
    else:
        imageio.imwrite(out, frames, extension=".gif", duration=1000.0 / fps, loop=0)
    return out


def render_log(
    log: Path | str,
    out: Path | str,
    episode: int | None = None,
    width: int = 480,
    height: int = 360,
) -> Path:
    """Render one episode of a log (file or folder) to ``out`` (``.mp4`` or ``.gif``, 30 fps).

    Args:
        log: an MCAP episode log, or a folder of them.
        out: the video to write; its suffix picks the format.
        episode: the ``episode_index`` to render; default the first episode of the log.
        width, height: frame size in pixels.

    Raises:
        ValueError: unknown suffix, or no episode with that index in the log.
        harness.records.logs.LogFormatError: the log is truncated or not an fpilco log.
    """
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"cannot write {out}: the video must end in one of {VIDEO_SUFFIXES}")
    episodes = read_episodes(log)
    if episode is None:
        chosen = episodes[0]
    else:
        matching = [candidate for candidate in episodes if candidate.episode_index == episode]
        if not matching:
            available = [candidate.episode_index for candidate in episodes]
            raise ValueError(f"{log} has no episode {episode}; it holds episodes {available}")
        chosen = matching[0]
    return write_video(render_episode(chosen, width=width, height=height), out)
