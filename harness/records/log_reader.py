"""Reading and checking MCAP episode logs (the layout: :mod:`harness.records.logs`); a
truncated, corrupt or foreign file raises :class:`LogFormatError` naming the file."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import zstandard
from jsonschema.exceptions import best_match
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader

from harness.records.episode import STATE_DIM, Episode
from harness.records.log_schema import (
    _FOOTER_RECORD_SIZE,
    _MCAP_MAGIC,
    _NANOSECONDS_PER_SECOND,
    _STEP_VALIDATORS,
    CONFIG_METADATA_NAME,
    EPISODE_METADATA_NAME,
    LIBRARY_PREFIX,
    MESSAGE_ENCODING,
    MJCF_ATTACHMENT_NAME,
    PROFILE,
    READABLE_FORMATS,
    SCHEMA_ENCODING,
    STEP_SCHEMA_NAME,
    STEP_SCHEMAS,
    STEP_TOPIC,
    LogFormatError,
)

_PARSE_ERRORS = (
    McapError,
    ValueError,
    struct.error,
    EOFError,
    KeyError,
    IndexError,
    OverflowError,
    zstandard.ZstdError,
)


class _Records:
    """The records of one MCAP file, gathered by a full CRC-checked scan."""

    def __init__(self) -> None:
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: list[Message] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, Attachment] = {}
        self.statistics: Statistics | None = None
        self.footer: Footer | None = None
        self.saw_data_end = False


def _check_summary(path: Path, data: bytes, footer: Footer) -> None:
    """The summary section and its CRC: checked by hand, as the ``mcap`` library's readers
    check the magic, the records, the data-section and chunk CRCs but not these."""
    if footer.summary_start == 0:
        raise LogFormatError(path, "MCAP file has no summary section (not written by fpilco)")
    footer_offset = len(data) - len(_MCAP_MAGIC) - _FOOTER_RECORD_SIZE
    if footer_offset < 0 or data[footer_offset] != Opcode.FOOTER:
        raise LogFormatError(path, "corrupt MCAP file: bytes after its footer and closing magic")
    if footer.summary_start >= footer_offset:
        raise LogFormatError(path, f"corrupt MCAP footer: summary_start {footer.summary_start} "
                             f"is past the footer at {footer_offset}")
    if footer.summary_crc != 0:
        computed = zlib.crc32(data[footer.summary_start : len(data) - len(_MCAP_MAGIC) - 4])
        if computed != footer.summary_crc:
            raise LogFormatError(path, f"corrupt MCAP summary: CRC {computed:#010x} != "
                                 f"footer's {footer.summary_crc:#010x}")


def _scan_records(path: Path) -> _Records:
    """Every record of ``path``, read by the ``mcap`` library with CRC validation (magic at
    both ends, every record, the data-section and chunk CRCs), then its summary checked."""
    data = path.read_bytes()
    records = _Records()
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            _keep(records, record)
    except _PARSE_ERRORS as error:
        if records.header is None:
            raise LogFormatError(path, "not an MCAP file (the MCAP magic bytes are missing)"
                                 ) from error
        raise LogFormatError(
            path, f"truncated or corrupt MCAP file ({type(error).__name__}: {error})"
        ) from error
    if records.header is None or records.footer is None or not records.saw_data_end:
        raise LogFormatError(path, "truncated MCAP file: header, data end or footer missing")
    _check_summary(path, data, records.footer)
    return records


def _keep(records: _Records, record: Any) -> None:
    """File ``record`` in ``records`` by its kind."""
    if isinstance(record, Header):
        records.header = record
    elif isinstance(record, DataEnd):
        records.saw_data_end = True
    elif isinstance(record, Schema):
        records.schemas[record.id] = record
    elif isinstance(record, Channel):
        records.channels[record.id] = record
    elif isinstance(record, Message):
        records.messages.append(record)
    elif isinstance(record, Metadata):
        records.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, Attachment):
        records.attachments[record.name] = record
    elif isinstance(record, Statistics):
        records.statistics = record
    elif isinstance(record, Footer):
        records.footer = record


def _check_fpilco_identity(path: Path, records: _Records) -> None:
    """The header is an fpilco log's (profile and library)."""
    header = records.header
    assert header is not None
    if header.profile != PROFILE or not header.library.startswith(LIBRARY_PREFIX):
        raise LogFormatError(
            path,
            f"not an fpilco episode log: MCAP header profile {header.profile!r}, library "
            f"{header.library!r} (expected profile {PROFILE!r} from library {LIBRARY_PREFIX}...)",
        )


def _check_step_channel(path: Path, records: _Records, format_version: int) -> None:
    """One step schema, the one of ``format_version``, and one channel of it."""
    step_schemas = [s for s in records.schemas.values() if s.name == STEP_SCHEMA_NAME]
    if len(step_schemas) != 1 or step_schemas[0].encoding != SCHEMA_ENCODING:
        found = [(s.name, s.encoding) for s in records.schemas.values()]
        raise LogFormatError(
            path, f"expected one {SCHEMA_ENCODING} schema {STEP_SCHEMA_NAME!r}, found {found}"
        )
    try:
        schema = json.loads(step_schemas[0].data)
    except ValueError as error:
        raise LogFormatError(path, f"schema {STEP_SCHEMA_NAME!r} is not JSON: {error}") from error
    if schema != STEP_SCHEMAS[format_version]:
        raise LogFormatError(path, f"schema {STEP_SCHEMA_NAME!r} differs from format "
                             f"version {format_version}'s")
    step_channels = [c for c in records.channels.values() if c.topic == STEP_TOPIC]
    if (
        len(records.channels) != 1
        or len(step_channels) != 1
        or step_channels[0].message_encoding != MESSAGE_ENCODING
        or step_channels[0].schema_id != step_schemas[0].id
    ):
        found = [(c.topic, c.message_encoding) for c in records.channels.values()]
        raise LogFormatError(
            path, f"expected exactly one {MESSAGE_ENCODING} channel {STEP_TOPIC!r} with schema "
            f"{STEP_SCHEMA_NAME!r}, found {found}",
        )


class _Facts(NamedTuple):
    """What the ``fpilco.episode`` record says was written (``num_steps`` control steps,
    ``num_steps + 1`` messages); ``has_frame_valid`` is False in format 2."""

    format_version: int
    episode_index: int
    num_steps: int
    action_size: int
    has_belief: bool
    has_frame_valid: bool


def _episode_facts(path: Path, records: _Records) -> _Facts:
    """The :class:`_Facts` of the ``fpilco.episode`` record, checked."""
    if CONFIG_METADATA_NAME not in records.metadata:
        raise LogFormatError(path, f"metadata record {CONFIG_METADATA_NAME!r} is missing")
    facts = records.metadata.get(EPISODE_METADATA_NAME)
    if facts is None:
        raise LogFormatError(path, f"metadata record {EPISODE_METADATA_NAME!r} is missing")
    try:
        format_version = json.loads(facts["format_version"])
        values = [json.loads(facts[key]) for key in
                  ("episode_index", "num_steps", "action_size", "has_belief")]
        has_frame_valid = json.loads(facts.get("has_frame_valid", "false"))
    except (KeyError, ValueError) as error:
        raise LogFormatError(
            path, f"metadata record {EPISODE_METADATA_NAME!r} is incomplete: {facts}"
        ) from error
    if format_version not in READABLE_FORMATS:
        raise LogFormatError(
            path, f"log format version {format_version}, this fpilco reads "
            f"{', '.join(map(str, READABLE_FORMATS))} (version 1 logs lack the final state; "
            "simulate them again)"
        )
    episode_index, num_steps, action_size, has_belief = values
    counts_are_ints = all(
        isinstance(value, int) and not isinstance(value, bool)
        for value in (episode_index, num_steps, action_size)
    )
    flags_are_bools = isinstance(has_belief, bool) and isinstance(has_frame_valid, bool)
    if not counts_are_ints or not flags_are_bools or num_steps < 1 or (
            has_frame_valid and format_version < 3):
        raise LogFormatError(path, f"metadata record {EPISODE_METADATA_NAME!r} is invalid: {facts}")
    return _Facts(format_version, episode_index, num_steps, action_size, has_belief,
                  has_frame_valid)


def _checked_step(path: Path, t: int, message, facts: _Facts) -> dict[str, Any]:
    """Step message ``t`` decoded, valid under its format's schema and consistent with its
    position and the episode's metadata (``LogFormatError`` otherwise)."""
    try:
        step = json.loads(message.data)
    except ValueError as error:
        raise LogFormatError(path, f"step message {t} is not JSON: {error}") from error
    violation = best_match(_STEP_VALIDATORS[facts.format_version].iter_errors(step))
    if violation is not None:
        raise LogFormatError(
            path, f"step message {t} violates {STEP_SCHEMA_NAME}: {violation.message}"
        )
    expected_time = step["timestamp"]["sec"] * _NANOSECONDS_PER_SECOND + step["timestamp"][
        "nsec"
    ]
    consistent = (
        step["step"] == t
        and message.sequence == t
        and step["episode"] == facts.episode_index
        and step["time_ns"] == expected_time == message.log_time == message.publish_time
        and (len(step["action"]) == facts.action_size if t < facts.num_steps
             else "action" not in step)
        and ("belief_mean" in step) == facts.has_belief
        and ("frame_valid" in step) == facts.has_frame_valid
    )
    if not consistent:
        raise LogFormatError(
            path, f"step message {t} is inconsistent with its position or the metadata"
        )
    return step


def read_episode(path: Path | str) -> Episode:
    """Read one episode log written by ``EpisodeLogWriter`` (format 2 or 3).

    Raises:
        FileNotFoundError: no file at ``path``.
        LogFormatError: the file is not MCAP, is MCAP from another writer, is truncated or
            corrupt, or its messages disagree with what its metadata says was written.
    """
    path = Path(path)
    records = _scan_records(path)
    _check_fpilco_identity(path, records)
    facts = _episode_facts(path, records)
    _check_step_channel(path, records, facts.format_version)
    num_states = facts.num_steps + 1
    if len(records.messages) != num_states:
        raise LogFormatError(
            path, f"{len(records.messages)} step messages, but {num_states} were written"
        )
    statistics = records.statistics
    if statistics is None or statistics.message_count != num_states:
        counted = None if statistics is None else statistics.message_count
        raise LogFormatError(
            path, f"summary statistics count {counted} messages, expected {num_states}"
        )
    steps = [_checked_step(path, t, message, facts) for t, message in enumerate(records.messages)]
    attachment = records.attachments.get(MJCF_ATTACHMENT_NAME)
    try:
        mjcf = "" if attachment is None else attachment.data.decode()
    except UnicodeDecodeError as error:
        raise LogFormatError(path, f"attachment {MJCF_ATTACHMENT_NAME!r} is not UTF-8") from error
    return Episode(**_step_arrays(path, steps, facts), episode_index=facts.episode_index,
                   metadata=records.metadata[CONFIG_METADATA_NAME], mjcf=mjcf)


def _step_arrays(path: Path, steps: list[dict[str, Any]], facts: _Facts) -> dict[str, Any]:
    """The :class:`Episode` arrays of the checked step messages (times must increase)."""
    time_ns = np.array([step["time_ns"] for step in steps], dtype=np.int64)
    later = np.flatnonzero(np.diff(time_ns) <= 0)
    if later.size:
        raise LogFormatError(path, f"step message {later[0] + 1}: time does not increase")
    arrays: dict[str, Any] = {
        "time_ns": time_ns,
        "latent_state": np.array([step["latent_state"] for step in steps], dtype=np.float64),
        "observation": np.array([step["observation"] for step in steps], dtype=np.float64),
        "action": np.array([step["action"] for step in steps[:-1]],
                           dtype=np.float64).reshape(facts.num_steps, facts.action_size),
        "cost": np.array([step["cost"] for step in steps], dtype=np.float64),
        "belief_mean": None, "belief_cov": None, "frame_valid": None,
    }
    if facts.has_belief:
        arrays["belief_mean"] = np.array([step["belief_mean"] for step in steps], dtype=np.float64)
        arrays["belief_cov"] = np.array([step["belief_cov"] for step in steps],
                                        dtype=np.float64).reshape(-1, STATE_DIM, STATE_DIM)
    if facts.has_frame_valid:
        arrays["frame_valid"] = np.array([step["frame_valid"] for step in steps], dtype=bool)
    return arrays


def read_episodes(path_or_dir: Path | str) -> list[Episode]:
    """Read one log file, or every ``*.mcap`` in a folder, sorted by episode index.

    Raises:
        FileNotFoundError: the path does not exist, or the folder holds no ``*.mcap`` file.
        LogFormatError: a file is not a valid fpilco episode log.
    """
    path = Path(path_or_dir)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"{path}: no *.mcap episode logs in this folder")
        episodes = [read_episode(file) for file in files]
        return sorted(episodes, key=lambda episode: episode.episode_index)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    return [read_episode(path)]
