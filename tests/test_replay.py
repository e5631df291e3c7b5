"""Replay of episode logs into rerun recordings, read back with rerun's own reader and CLI."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from fpilco_models import model_path

from algorithms.problem import STATE_NAMES
from harness.records.episode import Episode
from harness.records.logs import LogFormatError, read_episodes, write_episode
from harness.simulation.env import cartpole_mjcf
from harness.viewing.geometry import (
    covariance_ellipse,
    pole_geometry,
    pole_length_of,
    tip_covariance,
    tip_jacobian,
)
from harness.viewing.recording import recording_id_for, write_episode_recording
from harness.viewing.replay import default_output, replay
from harness.viewing.rrd import rerun_cli
from harness.viewing.server import (
    ViewerServer,
    _free_loopback_ports,
    start_viewer_server,
    viewer_url,
    wait_until_interrupted,
)

STEPS = 30  # control steps T: T + 1 states, T actions
STATES = STEPS + 1
STEP_NS = 33_333_333
SCENE_ENTITIES = {
    "/world/latent/cart",
    "/world/latent/pole",
    "/world/latent/tip",
    "/world/observed/pole",
    "/world/observed/tip",
}
BELIEF_SCENE_ENTITIES = {"/world/belief/pole", "/world/belief/tip", "/world/belief/tip_2sigma"}
SERIES_ENTITIES = {"/cost"} | {  # one row per state
    f"/state/{name}/{kind}" for name in STATE_NAMES for kind in ("latent", "observed")
}
ACTION_ENTITIES = {"/action/force"}  # one row per control step
BELIEF_SERIES_ENTITIES = {f"/state/{name}/belief_mean" for name in STATE_NAMES} | {
    f"/belief/variance/{name}" for name in STATE_NAMES
}


def make_episode(episode_index: int, with_belief: bool, steps: int = STEPS) -> Episode:
    """A swinging-up pole on a moving cart over ``steps`` control steps (``steps + 1`` states),
    noisy observations, optionally a filter belief."""
    rng = np.random.default_rng(episode_index)
    phase = np.linspace(0.0, 1.0, steps + 1)
    latent = np.stack(
        [0.3 * np.sin(2 * np.pi * phase), np.pi * (1 - phase), 0.6 * np.pi * np.cos(phase),
         -np.pi * np.ones(steps + 1)],
        axis=1,
    )
    observation = latent + 0.05 * rng.standard_normal(latent.shape)
    belief = {}
    if with_belief:
        scales = np.diag([0.01, 0.05, 0.1, 0.2]) * (1.0 + phase[:, None, None])
        belief = {
            "belief_mean": latent + 0.01 * rng.standard_normal(latent.shape),
            "belief_cov": scales @ np.swapaxes(scales, 1, 2) + 1e-4 * np.eye(4),
        }
    return Episode(
        time_ns=np.arange(1, steps + 2, dtype=np.int64) * STEP_NS,
        latent_state=latent,
        observation=observation,
        action=rng.uniform(-10.0, 10.0, (steps, 1)),
        cost=1.0 - np.exp(-phase),
        episode_index=episode_index,
        metadata={"seed": str(episode_index), "noise_factor": "3"},
        mjcf=model_path().read_text(),
        **belief,
    )


def write_log(folder: Path, episode: Episode) -> Path:
    return write_episode(folder / f"episode_{episode.episode_index:04d}.mcap", episode)


def read_recordings(rrd: Path) -> dict[str, dict[str, dict[str, list]]]:
    """``{recording_id: {entity_path: {column: values over rows}}}`` via rerun's RRD reader.

    Duration columns (the ``sim_time`` timeline) come back as integer nanoseconds.
    """
    reader = rr.chunk.RrdReader(rrd)
    recordings: dict[str, dict[str, dict[str, list]]] = {}
    for entry in reader.recordings():
        entities: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
        for chunk in reader.stream(store=entry).collect().stream():
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                column = batch.column(name)
                if pa.types.is_duration(column.type):
                    column = column.cast(pa.int64())
                entities[chunk.entity_path][name].extend(column.to_pylist())
        recordings[entry.recording_id] = entities
    return recordings


def verify_with_cli(rrd: Path) -> None:
    result = subprocess.run(
        [str(rerun_cli()), "rrd", "verify", str(rrd)],
        capture_output=True, text=True, check=False, timeout=60,
    )
    assert result.returncode == 0, result.stderr


def sorted_by_step(entity: dict[str, list], column: str) -> list:
    order = np.argsort(entity["step"])
    return [entity[column][index] for index in order]


def test_single_log_replays_to_rrd_beside_it(tmp_path: Path) -> None:
    episode = make_episode(0, with_belief=False)
    log = write_log(tmp_path, episode)

    out = replay([log])

    assert out == tmp_path / "episode_0000.rrd"
    verify_with_cli(out)
    recordings = read_recordings(out)
    assert list(recordings) == [recording_id_for(log, 0, episode)]
    entities = recordings[recording_id_for(log, 0, episode)]
    assert set(entities) >= SCENE_ENTITIES | SERIES_ENTITIES | ACTION_ENTITIES
    assert not (BELIEF_SCENE_ENTITIES | BELIEF_SERIES_ENTITIES) & set(entities)
    for path in SCENE_ENTITIES | SERIES_ENTITIES:  # every state x_0 .. x_T
        assert sorted(entities[path]["step"]) == list(range(STATES)), path
        assert sorted(entities[path]["sim_time"]) == episode.time_ns.tolist(), path
    for path in ACTION_ENTITIES:  # u_t at the time of x_t, none at the final state
        assert sorted(entities[path]["step"]) == list(range(STEPS)), path
        assert sorted(entities[path]["sim_time"]) == episode.time_ns[:-1].tolist(), path


def test_replayed_values_match_the_log(tmp_path: Path) -> None:
    episode = make_episode(3, with_belief=True)
    log = write_log(tmp_path, episode)
    out = replay([log], out=tmp_path / "nested" / "replay.rrd")
    entities = read_recordings(out)[recording_id_for(log, 0, episode)]

    _, latent_tip = pole_geometry(episode.latent_state)
    tips = np.array(sorted_by_step(entities["/world/latent/tip"], "Points3D:positions"))
    np.testing.assert_allclose(tips[:, 0, [0, 2]], latent_tip, atol=1e-6)
    _, observed_tip = pole_geometry(episode.observation)
    tips = np.array(sorted_by_step(entities["/world/observed/tip"], "Points3D:positions"))
    np.testing.assert_allclose(tips[:, 0, [0, 2]], observed_tip, atol=1e-6)

    costs = np.array(sorted_by_step(entities["/cost"], "Scalars:scalars"))[:, 0]
    np.testing.assert_array_equal(costs, episode.cost)
    assert len(costs) == STATES
    forces = np.array(sorted_by_step(entities["/action/force"], "Scalars:scalars"))[:, 0]
    np.testing.assert_array_equal(forces, episode.action[:, 0])
    assert len(forces) == STEPS
    for dim, name in enumerate(STATE_NAMES):
        variances = np.array(sorted_by_step(entities[f"/belief/variance/{name}"],
                                            "Scalars:scalars"))[:, 0]
        np.testing.assert_array_equal(variances, episode.belief_cov[:, dim, dim])
        means = np.array(sorted_by_step(entities[f"/state/{name}/belief_mean"],
                                        "Scalars:scalars"))[:, 0]
        np.testing.assert_array_equal(means, episode.belief_mean[:, dim])

    ellipses = sorted_by_step(entities["/world/belief/tip_2sigma"], "LineStrips3D:strips")
    _, belief_tip = pole_geometry(episode.belief_mean)
    covariances = tip_covariance(episode.belief_mean, episode.belief_cov)
    assert len(ellipses) == STATES
    # Every state's 2-sigma contour of the tip, the final one included. Rerun stores float32
    # points, so compare positions (~1e-8 m resolution here) at every state, and Mahalanobis
    # radii only at the horizontal pole (theta = pi / 2): hanging and upright (the first and
    # the final state) the tip's covariance is nearly singular in z.
    for step in range(STATES):
        contour = np.array(ellipses[step][0])
        np.testing.assert_array_equal(contour[:, 1], 0.0)
        expected = covariance_ellipse(belief_tip[step], covariances[step])
        np.testing.assert_allclose(contour[:, [0, 2]], expected, rtol=0, atol=1e-7)
    horizontal = STEPS // 2
    offsets = np.array(ellipses[horizontal][0])[:, [0, 2]] - belief_tip[horizontal]
    mahalanobis = np.einsum("ni,ij,nj->n", offsets, np.linalg.inv(covariances[horizontal]),
                            offsets)
    np.testing.assert_allclose(mahalanobis, 4.0, rtol=1e-4)


def test_pole_length_comes_from_the_logged_model(tmp_path: Path) -> None:
    episode = dataclasses.replace(make_episode(0, with_belief=False),
                                  mjcf=cartpole_mjcf(pole_length=0.35))
    assert pole_length_of(episode) == pytest.approx(0.35)
    log = write_log(tmp_path, episode)
    entities = read_recordings(replay([log]))[recording_id_for(log, 0, episode)]
    tips = np.array(sorted_by_step(entities["/world/latent/tip"], "Points3D:positions"))
    np.testing.assert_allclose(tips[:, 0, [0, 2]], pole_geometry(episode.latent_state, 0.35)[1],
                               atol=1e-6)
    assert pole_length_of(dataclasses.replace(episode, mjcf="")) == 0.2


def test_run_folder_gives_one_recording_per_episode(tmp_path: Path) -> None:
    run = tmp_path / "run"
    plain, filtered = make_episode(0, with_belief=False), make_episode(1, with_belief=True)
    write_log(run, plain)
    write_log(run, filtered)
    episodes = read_episodes(run)

    out = replay([run])

    assert out == tmp_path / "run.rrd"
    verify_with_cli(out)
    recordings = read_recordings(out)
    plain_id = recording_id_for(run, 0, episodes[0])
    filtered_id = recording_id_for(run, 1, episodes[1])
    assert set(recordings) == {plain_id, filtered_id}
    assert not (BELIEF_SCENE_ENTITIES | BELIEF_SERIES_ENTITIES) & set(recordings[plain_id])
    everything = (SCENE_ENTITIES | SERIES_ENTITIES | ACTION_ENTITIES | BELIEF_SCENE_ENTITIES
                  | BELIEF_SERIES_ENTITIES)
    assert everything <= set(recordings[filtered_id])
    for recording in recordings.values():
        assert sorted(recording["/world/latent/pole"]["step"]) == list(range(STATES))
        assert sorted(recording["/action/force"]["step"]) == list(range(STEPS))
    assert len(rr.chunk.RrdReader(out).blueprints()) == 1


def test_several_paths_go_into_one_file(tmp_path: Path) -> None:
    first = write_log(tmp_path / "a", make_episode(0, with_belief=False))
    second = write_log(tmp_path / "b", make_episode(0, with_belief=True))
    out = replay([first, second], out=tmp_path / "both.rrd")
    assert len(read_recordings(out)) == 2


def test_truncated_log_raises_log_format_error(tmp_path: Path) -> None:
    log = write_log(tmp_path, make_episode(0, with_belief=True))
    data = log.read_bytes()
    log.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match="truncated"):
        replay([log], out=tmp_path / "never.rrd")
    assert not (tmp_path / "never.rrd").exists()


def test_missing_log_and_wrong_suffix(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        replay([tmp_path / "absent.mcap"])
    log = write_log(tmp_path, make_episode(0, with_belief=False))
    with pytest.raises(ValueError, match=r"\.rrd"):
        replay([log], out=tmp_path / "replay.mp4")


def test_pole_geometry_matches_the_paper() -> None:
    l = 0.2
    states = np.array([
        [0.0, 0.0, 0.0, 0.0],
        [0.5, np.pi / 2, 1.0, 2.0],
        [-0.3, np.pi, 0.0, 0.0],
        [0.1, -np.pi / 6, 0.0, 0.0],
    ])
    cart, tip = pole_geometry(states, l)
    np.testing.assert_allclose(cart, [[0.0, 0.0], [0.5, 0.0], [-0.3, 0.0], [0.1, 0.0]])
    np.testing.assert_allclose(
        tip, [[0.0, l], [0.5 - l, 0.0], [-0.3, -l], [0.1 + l / 2, l * np.sqrt(3) / 2]],
        atol=1e-15,
    )
    single_cart, single_tip = pole_geometry(states[1], l=0.5)
    np.testing.assert_allclose(single_tip, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(single_cart, [0.5, 0.0])


def test_tip_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(0)
    step = 1e-6
    for state in rng.uniform(-np.pi, np.pi, (5, 4)):
        numeric = np.empty((2, 4))
        for dim in range(4):
            offset = np.zeros(4)
            offset[dim] = step
            numeric[:, dim] = (
                pole_geometry(state + offset, 0.3)[1] - pole_geometry(state - offset, 0.3)[1]
            ) / (2 * step)
        np.testing.assert_allclose(tip_jacobian(state, 0.3), numeric, atol=1e-8)


def test_tip_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(1)
    mean = np.array([0.2, 0.7, 0.5, -1.0])
    factor = rng.standard_normal((4, 4)) * 1e-3
    covariance = factor @ factor.T + np.diag([4e-6, 1e-5, 1e-4, 1e-4])
    samples = rng.multivariate_normal(mean, covariance, size=400_000)
    _, tips = pole_geometry(samples)
    estimate = np.cov(tips.T)
    predicted = tip_covariance(mean, covariance)
    # Monte Carlo error of a covariance entry ~ sqrt(2 / N) ~ 0.2 % of its scale.
    scale = np.sqrt(np.outer(np.diag(predicted), np.diag(predicted)))
    np.testing.assert_allclose(estimate / scale, predicted / scale, atol=0.015)
    batched = tip_covariance(np.stack([mean, mean]), np.stack([covariance, 2 * covariance]))
    np.testing.assert_allclose(batched, [predicted, 2 * predicted], rtol=1e-12)


def test_covariance_ellipse_is_the_two_sigma_contour() -> None:
    covariance = np.array([[4e-4, 1e-4], [1e-4, 1e-4]])
    center = np.array([0.1, 0.2])
    contour = covariance_ellipse(center, covariance)
    offsets = contour - center
    mahalanobis = np.einsum("ni,ij,nj->n", offsets, np.linalg.inv(covariance), offsets)
    np.testing.assert_allclose(mahalanobis, 4.0, rtol=1e-10)
    np.testing.assert_allclose(contour[0], contour[-1])


def _listening_addresses(port: int) -> set[str]:
    """IPv4/IPv6 addresses with a socket listening on ``port`` (from /proc/net/tcp*)."""
    addresses = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            address, port_hex = local.split(":")
            if state == "0A" and int(port_hex, 16) == port:
                addresses.add(address)
    return addresses


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_viewer_server_listens_on_loopback_only(tmp_path: Path) -> None:
    server = start_viewer_server()
    try:
        loopback = {"0100007F"}
        assert _listening_addresses(server.grpc_port) == loopback
        assert _listening_addresses(server.web_port) == loopback
        assert server.url.startswith(f"http://127.0.0.1:{server.web_port}/")
        episode = make_episode(0, with_belief=True)
        out = write_episode_recording(episode, tmp_path / "streamed.rrd", "streamed",
                                      grpc_url=server.grpc_url)
        assert server.process.poll() is None, server.log_tail()
    finally:
        server.close()
    assert server.process.returncode is not None
    assert set(read_recordings(out)["streamed"]) >= SCENE_ENTITIES | BELIEF_SCENE_ENTITIES


def test_free_loopback_ports_are_distinct_and_avoid_the_taken_ones():
    for _ in range(200):  # one port at a time, the system handed the same port out twice
        first, second = _free_loopback_ports(2)
        assert first != second
    taken = _free_loopback_ports(1)
    assert taken[0] not in _free_loopback_ports(3, taken=taken)
    with pytest.raises(ValueError, match="must differ"):
        start_viewer_server(grpc_port=taken[0], web_port=taken[0])


def test_viewer_url_points_the_web_viewer_at_the_grpc_server() -> None:
    assert viewer_url(9090, 9876) == (
        "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy")


def test_a_server_that_dies_is_reported_with_its_log() -> None:
    """The error names the exit code and the server's own last words (its log is read before
    ``close()`` closes it)."""
    log = tempfile.TemporaryFile()  # noqa: SIM115 (closed by ViewerServer.close)
    script = "import sys; sys.stderr.write('no GPU for the viewer'); sys.exit(3)"
    process = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.DEVNULL,
                               stdout=subprocess.DEVNULL, stderr=log)
    server = ViewerServer(process, viewer_url(1, 2), "rerun+http://127.0.0.1:2/proxy", 2, 1, log)
    with pytest.raises(RuntimeError, match="exited with 3: no GPU for the viewer"):
        wait_until_interrupted(server)
    assert log.closed


def test_default_output_is_beside_the_first_log(tmp_path: Path) -> None:
    log = write_log(tmp_path / "run", make_episode(0, with_belief=False))
    assert default_output(log) == tmp_path / "run" / "episode_0000.rrd"
    assert default_output(tmp_path / "run") == tmp_path / "run.rrd"


def test_lost_frames_replay_as_a_validity_series(tmp_path: Path) -> None:
    """A log of a camera that loses frames: ``camera/frame_valid`` is 1 at each delivered
    frame and 0 at each lost one; a log without lost frames has no such series."""
    episode = make_episode(1, with_belief=True)
    episode.frame_valid = np.arange(STATES) % 3 != 2
    log = write_log(tmp_path, episode)
    entities = read_recordings(replay([log]))[recording_id_for(log, 0, episode)]
    flags = np.array(sorted_by_step(entities["/camera/frame_valid"], "Scalars:scalars"))[:, 0]
    np.testing.assert_array_equal(flags, episode.frame_valid.astype(float))
    plain = write_log(tmp_path / "plain", make_episode(1, with_belief=True))
    plain_entities = read_recordings(replay([plain]))[
        recording_id_for(plain, 0, make_episode(1, with_belief=True))]
    assert "/camera/frame_valid" not in plain_entities
