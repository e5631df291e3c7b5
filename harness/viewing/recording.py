"""One episode as one rerun recording (layout, 3-D scene over time, time series), written to an
``.rrd`` and optionally streamed to a viewer: what ``fpilco replay`` shows of an episode."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from algorithms.problem import STATE_NAMES
from harness.records.episode import Episode
from harness.viewing.geometry import (
    covariance_ellipse,
    pole_geometry,
    pole_length_of,
    tip_covariance,
)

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


def _lines(color: tuple[int, int, int], name: str) -> rr.SeriesLines:
    """The style of a series drawn as a line (a continuous quantity)."""
    return rr.SeriesLines(colors=[color], names=[name])


def _points(color: tuple[int, int, int], name: str) -> rr.SeriesPoints:
    """The style of a series drawn as points (noisy readings, frame flags)."""
    return rr.SeriesPoints(colors=[color], names=[name], marker_sizes=[2.0])


def _send_series(recording: rr.RecordingStream, entity: str, times: list[rr.TimeColumn],
                 values: np.ndarray, style: rr.SeriesLines | rr.SeriesPoints) -> None:
    """Log ``style`` once (static) and ``values`` as the scalar column of ``entity`` over
    ``times``."""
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
    _send_series(recording, "cost", times, episode.cost, _lines(COST_COLOR, "cost"))
    if episode.frame_valid is not None:  # a camera that loses frames: 1 delivered, 0 lost
        _send_series(recording, "camera/frame_valid", times,
                     episode.frame_valid.astype(np.float64),
                     _points(OBSERVED_COLOR, "frame delivered"))
    action = np.asarray(episode.action, dtype=np.float64)
    action_times = [  # the last state has no action
        rr.TimeColumn("sim_time", duration=time_ns[:-1].astype("timedelta64[ns]")),
        rr.TimeColumn("step", sequence=np.arange(episode.num_steps)),
    ]
    for column, name in enumerate(_action_names(action.shape[1])):
        _send_series(recording, f"action/{name}", action_times, action[:, column],
                     _lines(ACTION_COLOR, name))
    for dim, name in enumerate(STATE_NAMES):
        _send_series(recording, f"state/{name}/latent", times, episode.latent_state[:, dim],
                     _lines(LATENT_POLE_COLOR, f"{name} latent"))
        _send_series(recording, f"state/{name}/observed", times, episode.observation[:, dim],
                     _points(OBSERVED_COLOR, f"{name} observed"))
        if episode.has_belief:
            _send_series(recording, f"state/{name}/belief_mean", times,
                         episode.belief_mean[:, dim], _lines(BELIEF_COLOR, f"{name} belief mean"))
            _send_series(recording, f"belief/variance/{name}", times,
                         episode.belief_cov[:, dim, dim], _lines(BELIEF_COLOR, f"var {name}"))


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

    Timelines ``sim_time`` (simulated time, a duration) and ``step`` (the state index ``t``).
    Entities: ``world/latent/{cart,pole,tip}`` (the true state), ``world/observed/{pole,tip}``
    (the camera), ``world/belief/{pole,tip,tip_2sigma}`` (the filter mean and the tip's 2-sigma
    ellipse, when logged); series ``cost``, ``state/<dim>/{latent,observed,belief_mean}`` and
    ``belief/variance/<dim>`` at every state ``x_0 .. x_T``, ``action/<name>`` at ``t < T``,
    and ``camera/frame_valid`` (1 delivered, 0 lost) for a camera that loses frames.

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
