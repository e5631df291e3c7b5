"""``fpilco replay``: episode logs (MCAP) to a rerun recording (``.rrd``), one per episode.

Each episode becomes one rerun recording (its own recording id, all under the application id
``fpilco``) on two timelines: ``sim_time`` (simulated time, a duration) and ``step`` (control
step index). Entities:

* ``world/latent/{cart,pole,tip}``: the true cartpole, from the latent state;
* ``world/observed/{pole,tip}``: the pole as the noisy camera observation places it;
* ``world/belief/{pole,tip,tip_2sigma}``: the filter's mean pole and the 2-sigma ellipse of the
  tip position (only when the log has belief channels);
* ``cost``, ``action/<name>``, ``state/<dim>/{latent,observed,belief_mean}`` and
  ``belief/variance/<dim>``: time series.

Several episodes are first written to one ``.rrd`` each, then merged by the rerun CLI
(``rerun rrd merge``), which keeps every recording id: rerun's file sink writes one recording per
file, and plain concatenation of ``.rrd`` files with footers is rejected by the reader.

``--serve`` starts the rerun CLI's web viewer and gRPC server bound to 127.0.0.1 only
(``rerun --serve-web --bind 127.0.0.1``, no file) and streams each recording to it as well as to
the file; the viewer is given no file because rerun 0.41 then follows the file for appended data
and keeps a core busy.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
import uuid
import xml.etree.ElementTree as ElementTree
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import rerun_cli as rerun_cli_package

from algorithms.problem import POLE_LENGTH, STATE_NAMES
from harness.records.episode import Episode
from harness.records.logs import read_episodes

APPLICATION_ID = "fpilco"
CART_HALF_SIZE = (0.1, 0.04, 0.04)

LATENT_CART_COLOR = (51, 115, 204)
LATENT_POLE_COLOR = (217, 153, 64)
LATENT_TIP_COLOR = (217, 51, 51)
OBSERVED_COLOR = (190, 90, 200)
BELIEF_COLOR = (40, 200, 220)
COST_COLOR = (230, 60, 60)
ACTION_COLOR = (90, 200, 90)

_RECORDING_NAMESPACE = uuid.UUID("6f1c2f8e-5a0e-4b8e-9d51-2b9a3c0f7e11")


def pole_geometry(
    state: np.ndarray, l: float = POLE_LENGTH
) -> tuple[np.ndarray, np.ndarray]:
    """Cart pivot and pole tip in the world (x, z) plane, in the paper's convention.

    Args:
        state: ``(..., D)`` states with ``D >= 2`` and ``state[..., :2] = [x_c, theta]``.
        l: pole length (m).

    Returns:
        ``(cart, tip)``, each ``(..., 2)``: ``cart = (x_c, 0)`` and
        ``tip = (x_c - l sin(theta), l cos(theta))``.
    """
    state = np.asarray(state, dtype=np.float64)
    cart_x, theta = state[..., 0], state[..., 1]
    cart = np.stack([cart_x, np.zeros_like(cart_x)], axis=-1)
    tip = np.stack([cart_x - l * np.sin(theta), l * np.cos(theta)], axis=-1)
    return cart, tip


def tip_jacobian(state: np.ndarray, l: float = POLE_LENGTH) -> np.ndarray:
    """Jacobian of the tip position (x, z) w.r.t. the full state, ``(..., 4)`` -> ``(..., 2, 4)``.

    Only ``x_c`` and ``theta`` move the tip: ``d tip / d(x_c, theta) =
    [[1, -l cos(theta)], [0, -l sin(theta)]]``; the velocity columns are zero.
    """
    state = np.asarray(state, dtype=np.float64)
    theta = state[..., 1]
    jacobian = np.zeros((*theta.shape, 2, 4))
    jacobian[..., 0, 0] = 1.0
    jacobian[..., 0, 1] = -l * np.cos(theta)
    jacobian[..., 1, 1] = -l * np.sin(theta)
    return jacobian


def tip_covariance(
    state_mean: np.ndarray, state_cov: np.ndarray, l: float = POLE_LENGTH
) -> np.ndarray:
    """Covariance of the tip position under a Gaussian state, linearised at the mean.

    Args:
        state_mean: ``(..., 4)`` mean state.
        state_cov: ``(..., 4, 4)`` state covariance.
        l: pole length (m).

    Returns:
        ``(..., 2, 2)`` ``J V J^T`` with ``J`` the tip Jacobian (:func:`tip_jacobian`) at the mean.
    """
    jacobian = tip_jacobian(state_mean, l)
    state_cov = np.asarray(state_cov, dtype=np.float64)
    covariance = jacobian @ state_cov @ np.swapaxes(jacobian, -1, -2)
    return 0.5 * (covariance + np.swapaxes(covariance, -1, -2))


def covariance_ellipse(
    center: np.ndarray, covariance: np.ndarray, n_sigma: float = 2.0, num_points: int = 48
) -> np.ndarray:
    """Closed contour of the ``n_sigma`` ellipse of a 2-D Gaussian.

    Args:
        center: ``(2,)`` mean.
        covariance: ``(2, 2)`` symmetric positive semi-definite covariance.
        n_sigma: Mahalanobis radius of the contour.
        num_points: points on the contour; the first is repeated at the end to close it.

    Returns:
        ``(num_points + 1, 2)`` contour points.
    """
    eigenvalues, eigenvectors = np.linalg.eigh(np.asarray(covariance, dtype=np.float64))
    radii = n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
    angles = np.linspace(0.0, 2.0 * np.pi, num_points + 1)
    unit_circle = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return np.asarray(center, dtype=np.float64) + (unit_circle * radii) @ eigenvectors.T


def pole_length_of(episode: Episode) -> float:
    """Pole length of the model an episode was simulated with: the ``tip`` site's distance from
    the pole's hinge in the episode's MJCF, or the paper's 0.2 m when the log has no MJCF."""
    if not episode.mjcf:
        return POLE_LENGTH
    root = ElementTree.fromstring(episode.mjcf)
    tip_site = root.find(".//site[@name='tip']")
    if tip_site is None or "pos" not in tip_site.attrib:
        return POLE_LENGTH
    return float(np.linalg.norm([float(value) for value in tip_site.attrib["pos"].split()]))


def _in_world(plane_points: np.ndarray) -> np.ndarray:
    """World (x, z) points ``(..., 2)`` to rerun 3-D points ``(..., 3)`` in the plane y = 0."""
    plane_points = np.asarray(plane_points, dtype=np.float64)
    zeros = np.zeros(plane_points.shape[:-1])
    return np.stack([plane_points[..., 0], zeros, plane_points[..., 1]], axis=-1)


def _action_names(num_action_dims: int) -> list[str]:
    return ["force"] if num_action_dims == 1 else [f"force_{k}" for k in range(num_action_dims)]


def default_blueprint(with_belief: bool) -> rrb.Blueprint:
    """The viewer layout: the 3-D cartpole beside the cost, action and per-dimension state plots."""
    state_views = [
        rrb.TimeSeriesView(origin=f"state/{name}", name=name) for name in STATE_NAMES
    ]
    plots: list[rrb.View | rrb.Container] = [
        rrb.TimeSeriesView(origin="cost", name="cost"),
        rrb.TimeSeriesView(origin="action", name="action"),
        rrb.Grid(*state_views),
    ]
    if with_belief:
        plots.append(rrb.TimeSeriesView(origin="belief/variance", name="belief variance"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="cartpole"),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _log_static_scene(recording: rr.RecordingStream, episode: Episode, l: float) -> None:
    recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    cart_positions = np.asarray(episode.latent_state)[:, 0]
    rail_half_length = max(1.0, float(np.max(np.abs(cart_positions))) + 0.5)
    recording.log(
        "world/rail",
        rr.LineStrips3D([[[-rail_half_length, 0.0, 0.0], [rail_half_length, 0.0, 0.0]]],
                        colors=[(140, 140, 150)], radii=0.004),
        static=True,
    )
    recording.log(
        "world/goal",
        rr.Points3D([[0.0, 0.0, l]], colors=[(50, 200, 80)], radii=0.015, labels=["goal"]),
        static=True,
    )
    description = {
        "episode_index": episode.episode_index,
        "steps": episode.num_steps,
        "pole_length": l,
        "has_belief": episode.has_belief,
        "metadata": episode.metadata,
    }
    recording.log(
        "episode/config",
        rr.TextDocument(json.dumps(description, indent=2, default=str), media_type="text/plain"),
        static=True,
    )
    if episode.mjcf:
        recording.log(
            "episode/mjcf", rr.TextDocument(episode.mjcf, media_type="text/plain"), static=True
        )


def _log_pole(
    recording: rr.RecordingStream,
    prefix: str,
    cart: np.ndarray,
    tip: np.ndarray,
    pole_color: tuple[int, int, int],
    tip_color: tuple[int, int, int],
) -> None:
    cart_3d, tip_3d = _in_world(cart), _in_world(tip)
    recording.log(
        f"{prefix}/pole", rr.LineStrips3D([[cart_3d, tip_3d]], colors=[pole_color], radii=0.006)
    )
    recording.log(f"{prefix}/tip", rr.Points3D([tip_3d], colors=[tip_color], radii=0.018))


def _log_scene_over_time(recording: rr.RecordingStream, episode: Episode, l: float) -> None:
    latent_cart, latent_tip = pole_geometry(episode.latent_state, l)
    observed_cart, observed_tip = pole_geometry(episode.observation, l)
    if episode.has_belief:
        belief_cart, belief_tip = pole_geometry(episode.belief_mean, l)
        belief_tip_cov = tip_covariance(episode.belief_mean, episode.belief_cov, l)
    for step in range(episode.num_states):
        recording.set_time("sim_time", duration=np.timedelta64(int(episode.time_ns[step]), "ns"))
        recording.set_time("step", sequence=step)
        recording.log(
            "world/latent/cart",
            rr.Boxes3D(centers=[_in_world(latent_cart[step])], half_sizes=[CART_HALF_SIZE],
                       colors=[LATENT_CART_COLOR], fill_mode="solid"),
        )
        _log_pole(recording, "world/latent", latent_cart[step], latent_tip[step],
                  LATENT_POLE_COLOR, LATENT_TIP_COLOR)
        _log_pole(recording, "world/observed", observed_cart[step], observed_tip[step],
                  OBSERVED_COLOR, OBSERVED_COLOR)
        if episode.has_belief:
            _log_pole(recording, "world/belief", belief_cart[step], belief_tip[step],
                      BELIEF_COLOR, BELIEF_COLOR)
            contour = covariance_ellipse(belief_tip[step], belief_tip_cov[step])
            recording.log(
                "world/belief/tip_2sigma",
                rr.LineStrips3D([_in_world(contour)], colors=[BELIEF_COLOR], radii=0.003),
            )


def _send_series(
    recording: rr.RecordingStream,
    entity: str,
    times: list[rr.TimeColumn],
    values: np.ndarray,
    color: tuple[int, int, int],
    name: str,
    as_points: bool = False,
) -> None:
    style = (
        rr.SeriesPoints(colors=[color], names=[name], marker_sizes=[2.0])
        if as_points
        else rr.SeriesLines(colors=[color], names=[name])
    )
    recording.log(entity, style, static=True)
    recording.send_columns(
        entity, indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64))
    )


def _log_time_series(recording: rr.RecordingStream, episode: Episode) -> None:
    time_ns = np.asarray(episode.time_ns, dtype=np.int64)
    times = [
        rr.TimeColumn("sim_time", duration=time_ns.astype("timedelta64[ns]")),
        rr.TimeColumn("step", sequence=np.arange(episode.num_states)),
    ]
    _send_series(recording, "cost", times, episode.cost, COST_COLOR, "cost")
    action = np.asarray(episode.action, dtype=np.float64)
    action_times = [  # the last state has no action
        rr.TimeColumn("sim_time", duration=time_ns[:-1].astype("timedelta64[ns]")),
        rr.TimeColumn("step", sequence=np.arange(episode.num_steps)),
    ]
    for column, name in enumerate(_action_names(action.shape[1])):
        _send_series(recording, f"action/{name}", action_times, action[:, column], ACTION_COLOR,
                     name)
    for dim, name in enumerate(STATE_NAMES):
        _send_series(recording, f"state/{name}/latent", times, episode.latent_state[:, dim],
                     LATENT_POLE_COLOR, f"{name} latent")
        _send_series(recording, f"state/{name}/observed", times, episode.observation[:, dim],
                     OBSERVED_COLOR, f"{name} observed", as_points=True)
        if episode.has_belief:
            _send_series(recording, f"state/{name}/belief_mean", times,
                         episode.belief_mean[:, dim], BELIEF_COLOR, f"{name} belief mean")
            _send_series(recording, f"belief/variance/{name}", times,
                         episode.belief_cov[:, dim, dim], BELIEF_COLOR, f"var {name}")


def recording_id_for(source: Path, position: int, episode: Episode) -> str:
    """A recording id that is stable across replays of the same log and distinct per episode."""
    key = f"{source.resolve()}#{position}#{episode.episode_index}"
    return str(uuid.uuid5(_RECORDING_NAMESPACE, key))


def write_episode_recording(
    episode: Episode,
    out: Path,
    recording_id: str,
    blueprint: rrb.Blueprint | None = None,
    grpc_url: str | None = None,
) -> Path:
    """Write one episode as one rerun recording to ``out`` (``.rrd``) and return ``out``.

    With ``grpc_url`` (``rerun+http://HOST:PORT/proxy``) the recording is also streamed to that
    rerun server.
    """
    l = pole_length_of(episode)
    recording = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    sinks: list[rr.FileSink | rr.GrpcSink] = [rr.FileSink(out)]
    if grpc_url is not None:
        sinks.append(rr.GrpcSink(grpc_url))
    recording.set_sinks(*sinks, default_blueprint=blueprint)
    recording.set_log_tick_enabled(False)
    recording.set_log_time_enabled(False)
    recording.send_recording_name(f"episode {episode.episode_index}")
    _log_static_scene(recording, episode, l)
    _log_scene_over_time(recording, episode, l)
    _log_time_series(recording, episode)
    recording.flush()
    recording.disconnect()
    return out


def rerun_cli() -> Path:
    """The rerun CLI binary that ships with rerun-sdk (``$RERUN_CLI_PATH`` overrides it).

    The binary itself, not ``python -m rerun_cli``: that wrapper does not pass a terminate signal
    on, so ending it would leave a viewer server running.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    binary = Path(override) if override else Path(rerun_cli_package.__file__).parent / "rerun"
    if not binary.is_file():
        raise FileNotFoundError(f"the rerun CLI is missing at {binary}; reinstall rerun-sdk")
    return binary


def merge_recordings(parts: Sequence[Path], out: Path) -> Path:
    """Merge ``.rrd`` files into one with ``rerun rrd merge``; every recording id is kept."""
    result = subprocess.run(
        [str(rerun_cli()), "rrd", "merge", *map(str, parts), "--output", str(out)],
        capture_output=True, text=True, check=False,
    )
    if result.returncode != 0:
        raise RuntimeError(f"rerun rrd merge failed ({result.returncode}): {result.stderr[-2000:]}")
    return out


def default_output(first_log: Path) -> Path:
    """``<name>.rrd`` beside the first log (a file ``run/ep.mcap`` or a folder ``run``)."""
    first_log = Path(first_log)
    stem = first_log.stem if first_log.is_file() else first_log.name
    return first_log.parent / f"{stem}.rrd"


def _free_loopback_ports(count: int, taken: Sequence[int] = ()) -> list[int]:
    """``count`` distinct free loopback ports, none of them in ``taken``.

    The probe sockets stay bound until all are chosen: probing one port at a time let the
    system hand the same port out twice (seen once in CI: the gRPC and web ports collided).
    """
    with contextlib.ExitStack() as stack:
        ports: list[int] = []
        while len(ports) < count:
            probe = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            probe.bind(("127.0.0.1", 0))
            port = int(probe.getsockname()[1])
            if port not in taken:
                ports.append(port)
        return ports


def viewer_url(web_port: int, grpc_port: int) -> str:
    """Address of the web viewer, pointed at the gRPC server that holds the recordings."""
    data_source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{web_port}/?url={data_source}"


@dataclass
class ViewerServer:
    """A running rerun web viewer and gRPC server (``rerun --serve-web``) on 127.0.0.1.

    Attributes:
        process: the rerun CLI process.
        url: the web viewer's address, to open in a browser.
        grpc_url: where SDKs send recordings (``rerun+http://127.0.0.1:PORT/proxy``).
        grpc_port, web_port: the two loopback ports it listens on.
        log: the server's stderr (a temporary file, so a long session never fills a pipe).
    """

    process: subprocess.Popen[bytes]
    url: str
    grpc_url: str
    grpc_port: int
    web_port: int
    log: IO[bytes]

    def log_tail(self, characters: int = 2000) -> str:
        """The end of the server's stderr."""
        self.log.seek(0)
        return self.log.read().decode(errors="replace")[-characters:]

    def close(self) -> None:
        """End the server (SIGTERM, then SIGKILL after 10 s)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()


def _accepts_connections(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.settimeout(0.5)
        return probe.connect_ex(("127.0.0.1", port)) == 0


def start_viewer_server(
    grpc_port: int | None = None, web_port: int | None = None, timeout_s: float = 30.0
) -> ViewerServer:
    """Start the rerun web viewer and its gRPC server, both bound to 127.0.0.1 only.

    The server starts empty: recordings are streamed to ``grpc_url``. (Handing it the ``.rrd``
    file instead makes rerun 0.41 follow the file for appended data, which keeps a core busy.)
    Free loopback ports are chosen when none are given. The caller ends it with ``close()``.

    Raises:
        RuntimeError: the server exited or did not listen within ``timeout_s``.
        ValueError: the two ports given are the same.
    """
    if grpc_port and web_port and grpc_port == web_port:
        raise ValueError(f"the gRPC and web ports must differ, both are {grpc_port}")
    given = [port for port in (grpc_port, web_port) if port]
    free = iter(_free_loopback_ports(2 - len(given), taken=given))
    grpc_port = grpc_port or next(free)
    web_port = web_port or next(free)
    command = [
        str(rerun_cli()), "--serve-web", "--bind", "127.0.0.1",
        "--port", str(grpc_port), "--web-viewer-port", str(web_port),
    ]
    log = tempfile.TemporaryFile(prefix="fpilco_rerun_server_")  # noqa: SIM115 (closed by close())
    process = subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log
    )
    server = ViewerServer(process, viewer_url(web_port, grpc_port),
                          f"rerun+http://127.0.0.1:{grpc_port}/proxy", grpc_port, web_port, log)
    deadline = time.monotonic() + timeout_s
    while not (_accepts_connections(grpc_port) and _accepts_connections(web_port)):
        if process.poll() is not None or time.monotonic() > deadline:
            error = server.log_tail()
            server.close()
            raise RuntimeError(f"the rerun viewer server did not start: {error}")
        time.sleep(0.1)
    return server


def _interrupt_on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def wait_until_interrupted(server: ViewerServer) -> None:
    """Print the viewer URL and block until Ctrl-C (or until the server exits), then end it.

    SIGTERM is handled like Ctrl-C meanwhile, so the server never outlives this process.
    """
    print(f"rerun web viewer (127.0.0.1 only): {server.url}\npress Ctrl-C to stop", flush=True)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous_handler = (
        signal.signal(signal.SIGTERM, _interrupt_on_sigterm) if in_main_thread else None
    )
    try:
        while server.process.poll() is None:
            time.sleep(0.5)
    finally:
        server.close()
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous_handler)
    if server.process.returncode not in (0, -signal.SIGTERM):
        raise RuntimeError(f"the rerun viewer server exited with {server.process.returncode}: "
                           f"{server.log_tail()}")


def replay(paths: Sequence[Path], out: Path | None = None, serve: bool = False) -> Path | None:
    """Convert episode logs into one rerun recording file, one recording id per episode.

    Args:
        paths: MCAP episode logs or folders of them (read with
            :func:`harness.records.logs.read_episodes`; a truncated or foreign file raises
            :class:`harness.records.logs.LogFormatError`).
        out: the ``.rrd`` to write; default ``<name>.rrd`` beside the first log.
        serve: also stream the recordings to a rerun web viewer served on 127.0.0.1 only, print
            its URL and block until Ctrl-C.

    Returns:
        The ``.rrd`` written.
    """
    if not paths:
        raise ValueError("replay needs at least one episode log or folder")
    sources: list[tuple[Path, int, Episode]] = []
    for path in map(Path, paths):
        if not path.exists():
            raise FileNotFoundError(f"no such episode log or folder: {path}")
        episodes = read_episodes(path)
        if not episodes:
            raise ValueError(f"no episodes in {path}")
        sources.extend((path, position, episode) for position, episode in enumerate(episodes))
    out = Path(out) if out is not None else default_output(Path(paths[0]))
    if out.suffix != ".rrd":
        raise ValueError(f"the recording must be a .rrd file, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    blueprint = default_blueprint(with_belief=any(episode.has_belief for *_, episode in sources))
    server = start_viewer_server() if serve else None
    try:
        grpc_url = None if server is None else server.grpc_url
        if len(sources) == 1:
            path, position, episode = sources[0]
            write_episode_recording(episode, out, recording_id_for(path, position, episode),
                                    blueprint, grpc_url)
        else:
            with tempfile.TemporaryDirectory(prefix="fpilco_replay_") as scratch:
                parts = [
                    write_episode_recording(
                        episode,
                        Path(scratch) / f"part_{index:05d}.rrd",
                        recording_id_for(path, position, episode),
                        blueprint if index == 0 else None,
                        grpc_url,
                    )
                    for index, (path, position, episode) in enumerate(sources)
                ]
                merge_recordings(parts, out)
    except BaseException:
        if server is not None:
            server.close()
        raise
    if server is not None:
        print(f"wrote {out}", flush=True)
        wait_until_interrupted(server)
    return out
