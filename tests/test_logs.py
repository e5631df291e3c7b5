"""MCAP episode logs: round trips, the standalone mcap reader's view, and rejection of bad files."""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from harness.records.episode import Episode
from harness.records.logs import (
    CONFIG_METADATA_NAME,
    EPISODE_METADATA_NAME,
    MJCF_ATTACHMENT_NAME,
    PROFILE,
    STEP_SCHEMA,
    STEP_SCHEMA_NAME,
    STEP_SCHEMAS,
    STEP_TOPIC,
    EpisodeLogWriter,
    LogFormatError,
    LoggedStep,
    encode_metadata,
    partial_path_for,
    read_episode,
    read_episodes,
    write_episode,
)

STEPS = 60  # control steps T: STEPS + 1 states, STEPS actions
STATES = STEPS + 1
MJCF_TEXT = '<mujoco model="cartpole"><worldbody/></mujoco>\n'
CONFIG = {"seed": 7, "noise_factor": 3.0, "steps": STEPS, "policy": "uniform_random",
          "versions": {"mujoco": "4.0.1"}}


def simulated_time_ns(states: int) -> np.ndarray:
    return np.array([round(t * 1e9 / 30) for t in range(states)], dtype=np.int64)


def make_episode(with_belief: bool, seed: int = 0, episode_index: int = 3) -> Episode:
    """A random episode of STEPS control steps (STATES states) whose floats use every bit
    (exact round trips must keep them)."""
    rng = np.random.default_rng(seed)
    belief_mean = belief_cov = None
    if with_belief:
        belief_mean = rng.normal(size=(STATES, 4))
        factors = rng.normal(size=(STATES, 4, 4))
        belief_cov = factors @ np.swapaxes(factors, 1, 2)
    return Episode(
        time_ns=simulated_time_ns(STATES),
        latent_state=rng.normal(size=(STATES, 4)),
        observation=rng.normal(size=(STATES, 4)) * 1e-7,
        action=rng.uniform(-10.0, 10.0, size=(STEPS, 1)),
        cost=rng.uniform(0.0, 1.0, size=STATES),
        belief_mean=belief_mean,
        belief_cov=belief_cov,
        episode_index=episode_index,
    )


@pytest.fixture
def log_file(tmp_path: Path) -> Path:
    return write_episode(tmp_path / "episode_0003.mcap", make_episode(with_belief=True),
                         config=CONFIG, mjcf=MJCF_TEXT)


@pytest.mark.parametrize("with_belief", [False, True])
def test_round_trip_is_exact(tmp_path: Path, with_belief: bool) -> None:
    episode = make_episode(with_belief)
    path = write_episode(tmp_path / "episode_0003.mcap", episode, config=CONFIG, mjcf=MJCF_TEXT)
    assert path == tmp_path / "episode_0003.mcap"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_0003.mcap"]

    read = read_episode(path)
    assert (read.num_steps, read.num_states) == (STEPS, STATES)
    assert read.latent_state.shape == (STATES, 4) and read.action.shape == (STEPS, 1)
    for name in ("time_ns", "latent_state", "observation", "action", "cost"):
        np.testing.assert_array_equal(getattr(read, name), getattr(episode, name), err_msg=name)
        assert getattr(read, name).shape == getattr(episode, name).shape
    assert read.time_ns.dtype == np.int64
    assert read.has_belief == with_belief
    if with_belief:
        np.testing.assert_array_equal(read.belief_mean, episode.belief_mean)
        np.testing.assert_array_equal(read.belief_cov, episode.belief_cov)
    else:
        assert read.belief_mean is None and read.belief_cov is None
    assert read.episode_index == 3
    assert read.mjcf == MJCF_TEXT
    assert read.metadata == encode_metadata(CONFIG)
    assert json.loads(read.metadata["versions"]) == {"mujoco": "4.0.1"}


def test_rewriting_a_read_episode_gives_the_same_bytes(tmp_path: Path, log_file: Path) -> None:
    copy = write_episode(tmp_path / "copy.mcap", read_episode(log_file))
    assert copy.read_bytes() == log_file.read_bytes()


def test_metadata_values_are_strings_and_non_strings_are_json() -> None:
    encoded = encode_metadata({"name": "run", "seed": 7, "noise": 3.0, "flag": True,
                               "seeds": [[7, 0], [7, 1]]})
    assert encoded == {"name": "run", "seed": "7", "noise": "3.0", "flag": "true",
                       "seeds": "[[7, 0], [7, 1]]"}


def test_standalone_mcap_reader_sees_schema_channel_metadata_and_attachment(
    log_file: Path,
) -> None:
    with open(log_file, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        header = reader.get_header()
        assert header.profile == PROFILE
        assert header.library.startswith("fpilco/")

        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert [(s.name, s.encoding) for s in summary.schemas.values()] == [
            (STEP_SCHEMA_NAME, "jsonschema")
        ]
        assert json.loads(next(iter(summary.schemas.values())).data) == STEP_SCHEMA
        assert [(c.topic, c.message_encoding) for c in summary.channels.values()] == [
            (STEP_TOPIC, "json")
        ]
        assert summary.statistics.message_count == STATES

        messages = list(reader.iter_messages(topics=[STEP_TOPIC]))
        assert len(messages) == STATES

        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
        assert metadata[CONFIG_METADATA_NAME] == encode_metadata(CONFIG)
        assert all(isinstance(value, str) for value in metadata[CONFIG_METADATA_NAME].values())
        assert json.loads(metadata[EPISODE_METADATA_NAME]["num_steps"]) == STEPS

        attachments = list(reader.iter_attachments())
        assert [(a.name, a.media_type) for a in attachments] == [
            (MJCF_ATTACHMENT_NAME, "application/xml")
        ]
        assert attachments[0].data.decode() == MJCF_TEXT


def test_messages_validate_and_carry_simulated_time(log_file: Path) -> None:
    with open(log_file, "rb") as stream:
        reader = make_reader(stream)
        messages = list(reader.iter_messages(log_time_order=False))
    schema = json.loads(messages[0][0].data)
    validator_class = jsonschema.validators.validator_for(schema)
    validator_class.check_schema(schema)
    validator = validator_class(schema)

    expected_times = simulated_time_ns(STATES)
    log_times = [message.log_time for _, _, message in messages]
    assert log_times == expected_times.tolist()
    assert np.all(np.diff(log_times) > 0)
    for t, (_, channel, message) in enumerate(messages):
        decoded = json.loads(message.data)
        validator.validate(decoded)
        assert channel.topic == STEP_TOPIC
        assert message.publish_time == message.log_time == decoded["time_ns"]
        assert decoded["timestamp"]["sec"] * 10**9 + decoded["timestamp"]["nsec"] == log_times[t]
        assert decoded["step"] == t and message.sequence == t
        assert len(decoded["belief_cov"]) == 16
        # Every state but the final one carries the action taken from it.
        assert ("action" in decoded) == (t < STEPS), t
    assert len(messages) == STATES


def test_schema_rejects_a_malformed_step() -> None:
    validator = jsonschema.Draft202012Validator(STEP_SCHEMA)
    step = {"timestamp": {"sec": 0, "nsec": 0}, "time_ns": 0, "step": 0, "episode": 0,
            "latent_state": [0.0] * 4, "observation": [0.0] * 4, "action": [1.0], "cost": 0.5}
    assert validator.is_valid(step)
    final_state = {key: value for key, value in step.items() if key != "action"}
    assert validator.is_valid(final_state)  # the last message has no action
    assert not validator.is_valid({**step, "action": []})
    assert not validator.is_valid({**step, "latent_state": [0.0] * 3})
    assert not validator.is_valid({**step, "belief_mean": [0.0] * 4})
    assert not validator.is_valid({key: value for key, value in step.items() if key != "cost"})


@pytest.mark.parametrize("keep_fraction", [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99])
def test_truncated_file_is_rejected(tmp_path: Path, log_file: Path, keep_fraction: float) -> None:
    data = log_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep_fraction)])
    with pytest.raises(LogFormatError, match=r"cut\.mcap") as error:
        read_episode(cut)
    assert "truncated" in str(error.value) or "not an MCAP file" in str(error.value)


@pytest.mark.parametrize("dropped_bytes", [1, 8, 8 + 29, 8 + 29 + 1])
def test_file_without_footer_is_rejected(
    tmp_path: Path, log_file: Path, dropped_bytes: int
) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log_file.read_bytes()[:-dropped_bytes])
    with pytest.raises(LogFormatError, match="truncated"):
        read_episode(cut)


def test_every_sampled_byte_flip_is_detected(tmp_path: Path, log_file: Path) -> None:
    data = log_file.read_bytes()
    damaged = tmp_path / "damaged.mcap"
    for position in range(0, len(data), max(1, len(data) // 150)):
        corrupted = bytearray(data)
        corrupted[position] ^= 0x5A
        damaged.write_bytes(bytes(corrupted))
        with pytest.raises(LogFormatError):
            read_episode(damaged)


def test_bytes_after_the_closing_magic_are_refused(tmp_path: Path, log_file: Path) -> None:
    """The ``mcap`` library stops reading at the closing magic; a file with more after it
    (two logs concatenated, a partial overwrite) is not one fpilco wrote."""
    longer = tmp_path / "longer.mcap"
    longer.write_bytes(log_file.read_bytes() + b"\x00" * 40)
    with pytest.raises(LogFormatError, match=r"longer\.mcap: corrupt MCAP file"):
        read_episode(longer)


def test_a_damaged_summary_is_caught_by_its_crc(tmp_path: Path, log_file: Path) -> None:
    """The summary CRC, which the library's readers do not check, is checked by hand."""
    from mcap.stream_reader import StreamReader

    data = log_file.read_bytes()
    footer = [r for r in StreamReader(io.BytesIO(data)).records if type(r).__name__ == "Footer"]
    damaged = bytearray(data)
    damaged[footer[0].summary_start + 20] ^= 0x01
    (tmp_path / "summary.mcap").write_bytes(bytes(damaged))
    with pytest.raises(LogFormatError, match="corrupt MCAP summary: CRC"):
        read_episode(tmp_path / "summary.mcap")


@pytest.mark.parametrize("content", [b"", b"hello, this is not MCAP\n" * 20])
def test_non_mcap_file_is_rejected(tmp_path: Path, content: bytes) -> None:
    foreign = tmp_path / "foreign.mcap"
    foreign.write_bytes(content)
    with pytest.raises(LogFormatError, match=r"foreign\.mcap: not an MCAP file"):
        read_episode(foreign)


def write_plain_mcap(path: Path, profile: str = "", schema_name: str = "Plain") -> None:
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile=profile)
        schema_id = writer.register_schema(
            name=schema_name, encoding="jsonschema", data=json.dumps({"type": "object"}).encode()
        )
        channel_id = writer.register_channel(STEP_TOPIC, "json", schema_id)
        for t in range(3):
            writer.add_message(channel_id, log_time=t, publish_time=t, data=b'{"x": 1}')
        writer.finish()


def test_mcap_from_another_writer_is_rejected(tmp_path: Path) -> None:
    plain = tmp_path / "plain.mcap"
    write_plain_mcap(plain)
    with pytest.raises(LogFormatError, match=r"plain\.mcap: not an fpilco episode log"):
        read_episode(plain)


def test_mcap_with_the_profile_but_a_foreign_schema_is_rejected(tmp_path: Path) -> None:
    plain = tmp_path / "impostor.mcap"
    write_plain_mcap(plain, profile=PROFILE)
    with pytest.raises(LogFormatError, match="not an fpilco episode log"):
        read_episode(plain)


def write_handmade_log(path: Path, format_version: int, num_steps: int, messages: int,
                       schema: dict | None = None, final_without_action: bool = True,
                       facts: dict | None = None) -> None:
    """An fpilco-looking log written with the plain mcap writer, for files our writer refuses
    to make: ``messages`` step messages (the last without an action when
    ``final_without_action``) under metadata that claims ``num_steps`` control steps (and
    ``facts`` more), with the step schema of ``format_version`` unless ``schema``."""
    import harness.records.logs as logs

    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile=PROFILE, library=logs.LIBRARY)
        schema_id = writer.register_schema(
            STEP_SCHEMA_NAME, "jsonschema",
            json.dumps(STEP_SCHEMAS.get(format_version, STEP_SCHEMA) if schema is None
                       else schema).encode(),
        )
        channel_id = writer.register_channel(STEP_TOPIC, "json", schema_id)
        writer.add_metadata(CONFIG_METADATA_NAME, {})
        writer.add_metadata(EPISODE_METADATA_NAME, encode_metadata(
            {"format_version": format_version, "episode_index": 0, "num_steps": num_steps,
             "action_size": 1, "has_belief": False, **(facts or {})}))
        for t in range(messages):
            step = {"timestamp": {"sec": 0, "nsec": t}, "time_ns": t, "step": t, "episode": 0,
                    "latent_state": [0.0] * 4, "observation": [0.0] * 4, "action": [0.0],
                    "cost": 1.0}
            if final_without_action and t == messages - 1:
                del step["action"]
            writer.add_message(channel_id, log_time=t, publish_time=t, sequence=t,
                               data=json.dumps(step).encode())
        writer.finish()


def test_handmade_log_is_read(tmp_path: Path) -> None:
    """The hand-made file of the tests below is valid when its parts agree (so the tests below
    fail for the reason they name)."""
    path = tmp_path / "handmade.mcap"
    write_handmade_log(path, format_version=2, num_steps=2, messages=3)
    episode = read_episode(path)
    assert (episode.num_steps, episode.num_states) == (2, 3)
    assert episode.action.shape == (2, 1)


def test_missing_messages_are_detected(tmp_path: Path) -> None:
    """A file whose metadata promises more states than it holds is rejected."""
    path = tmp_path / "short.mcap"
    write_handmade_log(path, format_version=2, num_steps=3, messages=3)
    with pytest.raises(LogFormatError, match="3 step messages, but 4 were written"):
        read_episode(path)


def test_a_last_message_with_an_action_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "no_final_state.mcap"
    write_handmade_log(path, format_version=2, num_steps=2, messages=3,
                       final_without_action=False)
    with pytest.raises(LogFormatError, match="step message 2 is inconsistent"):
        read_episode(path)


def version_1_schema() -> dict:
    """The step schema of log format 1: one message per control step, each with an action."""
    schema = copy.deepcopy(STEP_SCHEMA)
    schema["description"] = ("One control step of the noisy cartpole (state order "
                             "[x_c, theta, xdot_c, thetadot]).")
    schema["properties"]["action"]["description"] = (
        "Force applied from t to t+1 (N), after clipping")
    schema["required"] = ["timestamp", "time_ns", "step", "episode", "latent_state",
                          "observation", "action", "cost"]
    return schema


def test_a_version_1_log_is_refused_with_its_version(tmp_path: Path) -> None:
    """Format 1 had T messages, all with actions, and num_steps = T: no final state."""
    path = tmp_path / "version_1.mcap"
    write_handmade_log(path, format_version=1, num_steps=3, messages=3,
                       schema=version_1_schema(), final_without_action=False)
    with pytest.raises(LogFormatError, match=r"version_1\.mcap") as error:
        read_episode(path)
    # The metadata's version answers before the schema (which format 1's also fails).
    assert "log format version 1" in str(error.value)


def test_version_1_metadata_is_refused_with_a_clear_message(tmp_path: Path) -> None:
    """Even with today's schema, a file that says it is format 1 is refused, and the message
    says why and what to do."""
    path = tmp_path / "version_1.mcap"
    write_handmade_log(path, format_version=1, num_steps=2, messages=3)
    with pytest.raises(LogFormatError, match="log format version 1, this fpilco reads 2") as error:
        read_episode(path)
    assert "simulate them again" in str(error.value)


GOOD_STEP = {
    "time_ns": 0,
    "latent_state": np.zeros(4),
    "observation": np.zeros(4),
    "action": np.array([1.0]),
    "cost": 0.5,
}
FINAL_STATE = {**GOOD_STEP, "time_ns": 1, "action": None}


def test_crash_inside_writer_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    episode = make_episode(with_belief=False)
    with (
        pytest.raises(RuntimeError, match="simulated crash"),
        EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer,
    ):
        for t in range(10):
            writer.log_step(LoggedStep(int(episode.time_ns[t]), episode.latent_state[t],
                            episode.observation[t], episode.action[t], episode.cost[t]))
        writer.log_step(LoggedStep(int(episode.time_ns[10]), episode.latent_state[10],
                        episode.observation[10], None, episode.cost[10]))
        assert partial_path_for(path).exists() and not path.exists()
        raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


def test_episode_without_states_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    with (
        pytest.raises(ValueError, match="ends with its final state"),
        EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0),
    ):
        pass
    assert list(tmp_path.iterdir()) == []


def test_finishing_without_a_final_state_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    with (
        pytest.raises(ValueError, match="ends with its final state"),
        EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer,
    ):
        writer.log_step(LoggedStep(**GOOD_STEP))
        writer.log_step(LoggedStep(**{**GOOD_STEP, "time_ns": 1}))
        assert writer.num_steps == 2
    assert list(tmp_path.iterdir()) == []  # neither the file nor its partial


def test_a_step_after_the_final_state_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    with EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer:
        writer.log_step(LoggedStep(**GOOD_STEP))
        writer.log_step(LoggedStep(**FINAL_STATE))
        for late in ({**GOOD_STEP, "time_ns": 2}, {**FINAL_STATE, "time_ns": 2}):
            with pytest.raises(ValueError, match="must be the last one"):
                writer.log_step(LoggedStep(**late))
        assert writer.num_steps == 2
    episode = read_episode(path)  # the refused steps left no trace
    assert (episode.num_steps, episode.num_states) == (1, 2)
    assert episode.time_ns.tolist() == [0, 1]


def test_a_first_state_without_an_action_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    with EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer:
        with pytest.raises(ValueError, match="first state needs an action"):
            writer.log_step(LoggedStep(**{**GOOD_STEP, "action": None}))
        assert writer.num_steps == 0
        writer.log_step(LoggedStep(**GOOD_STEP))
        writer.log_step(LoggedStep(**FINAL_STATE))
    assert read_episode(path).action.tolist() == [[1.0]]


@pytest.mark.parametrize(
    "changes",
    [
        {"latent_state": np.zeros(3)},
        {"latent_state": np.zeros((4, 1))},
        {"observation": np.zeros(5)},
        {"action": np.zeros((1, 1))},
        {"action": np.zeros(0)},
        {"cost": np.zeros(2)},
        {"belief_mean": np.zeros(4)},
        {"belief_mean": np.zeros(4), "belief_cov": np.zeros(16)},
        {"belief_mean": np.zeros(3), "belief_cov": np.zeros((4, 4))},
        {"latent_state": np.array([0.0, np.nan, 0.0, 0.0])},
        {"cost": float("inf")},
        {"time_ns": -1},
        {"time_ns": 0.5},
    ],
)
def test_bad_step_raises_value_error(tmp_path: Path, changes: dict) -> None:
    path = tmp_path / "episode_0000.mcap"
    with EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer:
        with pytest.raises(ValueError):
            writer.log_step(LoggedStep(**{**GOOD_STEP, **changes}))
        writer.log_step(LoggedStep(**GOOD_STEP))
        writer.log_step(LoggedStep(**FINAL_STATE))
    assert read_episode(path).num_steps == 1


def test_steps_must_agree_with_earlier_steps(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    with EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer:
        writer.log_step(LoggedStep(**GOOD_STEP))
        with pytest.raises(ValueError, match="increase"):
            writer.log_step(LoggedStep(**GOOD_STEP))
        with pytest.raises(ValueError, match="size"):
            writer.log_step(LoggedStep(**{**GOOD_STEP, "time_ns": 1, "action": np.zeros(2)}))
        with pytest.raises(ValueError, match="every step or at none"):
            writer.log_step(LoggedStep(**{**GOOD_STEP, "time_ns": 1, "belief_mean": np.zeros(4),
                               "belief_cov": np.eye(4)}))
        writer.log_step(LoggedStep(**{**GOOD_STEP, "time_ns": 1}))
        with pytest.raises(ValueError, match="every step or at none"):
            writer.log_step(LoggedStep(**{**FINAL_STATE, "time_ns": 2, "belief_mean": np.zeros(4),
                               "belief_cov": np.eye(4)}))
        writer.log_step(LoggedStep(**{**FINAL_STATE, "time_ns": 2}))
    episode = read_episode(path)
    assert (episode.num_steps, episode.num_states) == (2, 3)


def test_read_episodes_sorts_a_folder_by_episode_index(tmp_path: Path) -> None:
    for name, index in [("a.mcap", 2), ("b.mcap", 0), ("c.mcap", 1)]:
        write_episode(tmp_path / name, make_episode(False, seed=index, episode_index=index),
                      config=CONFIG, mjcf=MJCF_TEXT)
    (tmp_path / ".d.mcap.partial").write_bytes(b"half a file")
    (tmp_path / "config.json").write_text("{}")
    episodes = read_episodes(tmp_path)
    assert [episode.episode_index for episode in episodes] == [0, 1, 2]
    np.testing.assert_array_equal(episodes[1].latent_state,
                                  make_episode(False, seed=1).latent_state)
    assert len(read_episodes(tmp_path / "a.mcap")) == 1


def test_read_episodes_of_an_empty_or_missing_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"no \*\.mcap"):
        read_episodes(tmp_path)
    with pytest.raises(FileNotFoundError):
        read_episodes(tmp_path / "missing")


def _with_lost_frames(episode: Episode, seed: int = 1) -> Episode:
    frame_valid = np.random.default_rng(seed).random(episode.num_states) > 0.3
    frame_valid[0] = True
    episode.frame_valid = frame_valid
    return episode


@pytest.mark.parametrize("with_belief", [False, True])
def test_lost_frames_round_trip_in_format_3(tmp_path: Path, with_belief: bool) -> None:
    """A camera that loses frames: each message says whether its frame was delivered, the
    reader gives the flags back, and a log without them reads back with ``None``."""
    episode = _with_lost_frames(make_episode(with_belief))
    path = write_episode(tmp_path / "lost.mcap", episode, config=CONFIG, mjcf=MJCF_TEXT)
    read = read_episode(path)
    assert read.frame_valid.dtype == bool
    np.testing.assert_array_equal(read.frame_valid, episode.frame_valid)
    assert not read.frame_valid.all()
    np.testing.assert_array_equal(read.observation, episode.observation)
    reader = make_reader(io.BytesIO(path.read_bytes()))
    flags = [json.loads(message.data)["frame_valid"] for _, _, message in reader.iter_messages()]
    assert flags == [bool(v) for v in episode.frame_valid]
    assert read_episode(write_episode(tmp_path / "all.mcap", make_episode(with_belief))
                        ).frame_valid is None


def test_frame_validity_must_be_a_bool_at_every_step_or_none(tmp_path: Path) -> None:
    path = tmp_path / "episode_0000.mcap"
    with EpisodeLogWriter(path, CONFIG, MJCF_TEXT, episode_index=0) as writer:
        with pytest.raises(ValueError, match="frame_valid must be a bool"):
            writer.log_step(LoggedStep(**GOOD_STEP, frame_valid=1))
        writer.log_step(LoggedStep(**GOOD_STEP, frame_valid=False))
        with pytest.raises(ValueError, match="every step or at none"):
            writer.log_step(LoggedStep(**{**FINAL_STATE, "time_ns": 1}))
        writer.log_step(LoggedStep(**{**FINAL_STATE, "time_ns": 1}, frame_valid=np.bool_(True)))
    assert read_episode(path).frame_valid.tolist() == [False, True]
    with pytest.raises(ValueError, match=r"frame_valid must be a \(61,\) bool array"):
        Episode(**{**vars(make_episode(False)), "frame_valid": np.ones(61)})


def test_a_format_2_log_is_read_without_frame_validity(tmp_path: Path) -> None:
    """Logs written before format 3 (schema without ``frame_valid``, no ``has_frame_valid``
    fact) still load: a hand-made one and one written by the fpilco of the learning
    benchmark's first runs (``tests/data/format2_episode.mcap``)."""
    path = tmp_path / "format2.mcap"
    write_handmade_log(path, format_version=2, num_steps=2, messages=3)
    assert read_episode(path).frame_valid is None
    committed = read_episode(Path(__file__).parent / "data" / "format2_episode.mcap")
    assert committed.frame_valid is None and committed.num_steps == 60
    assert np.all(np.isfinite(committed.observation)) and "<mujoco" in committed.mjcf


@pytest.mark.parametrize("format_version, schema_version, facts, problem", [
    (2, 3, {}, "differs from format version 2"),
    (3, 2, {}, "differs from format version 3"),
    (2, 2, {"has_frame_valid": True}, "is invalid"),
    (3, 3, {"has_frame_valid": 1}, "is invalid"),
    (3, 3, {"has_frame_valid": True}, "step message 0 is inconsistent"),
])
def test_frame_validity_disagreeing_with_the_format_is_refused(
        tmp_path: Path, format_version: int, schema_version: int, facts: dict,
        problem: str) -> None:
    path = tmp_path / "bad.mcap"
    write_handmade_log(path, format_version=format_version, num_steps=2, messages=3,
                       schema=STEP_SCHEMAS[schema_version], facts=facts)
    with pytest.raises(LogFormatError, match=problem):
        read_episode(path)
