"""MCAP episode logs: one crash-safe file per episode, readable by Foxglove and by ``read_episode``.

The format is :mod:`harness.records.log_schema`, the writer :mod:`harness.records.log_writer`,
the reader :mod:`harness.records.log_reader`; this module gathers their public names.

File layout (``FORMAT_VERSION`` 3; format 2, the same without ``frame_valid``, is still read):

* header: profile ``"fpilco"``, library ``"fpilco/<version> (mcap-python/<version>)"``;
* one JSON Schema (``jsonschema`` schema encoding) named ``"fpilco.CartpoleStep"`` and one channel
  ``/cartpole/step`` (``json`` message encoding); one message per state ``x_0 .. x_T`` of an
  episode of ``T`` control steps, with log time and publish time equal to the simulated time in
  nanoseconds and ``sequence`` equal to ``t``. A message holds ``timestamp`` ({sec, nsec},
  Foxglove's time), ``time_ns``, ``step``, ``episode``, ``latent_state`` (4), ``observation`` (4),
  ``cost`` and, only when a filter ran, ``belief_mean`` (4) and ``belief_cov`` (16 numbers: the
  4x4 covariance row-major) and, only for a camera that loses frames, ``frame_valid`` (false:
  the frame was lost and ``observation`` repeats the last delivered reading); every message
  but the last holds the ``action`` (F) applied from
  ``t`` to ``t + 1``, the last (the state the final action reached) none;
* metadata ``"fpilco.config"``: the run configuration (string values; other values JSON-encoded);
* metadata ``"fpilco.episode"``: format version, episode index, number of control steps ``T``
  (``T + 1`` messages), action size, whether belief fields and (format 3) frame validities
  are present, written when the episode is finished so the reader can check that no message
  is missing;
* attachment ``"cartpole.xml"`` (``application/xml``): the MJCF of the simulated model.

A file is written under a hidden partial name (``.episode_0003.mcap.partial``) in the same folder
and renamed with ``os.replace`` only once it is complete, so a crash never leaves a half-written
file under the final name; on error the partial file is removed.

Floats are written with Python's shortest round-trip representation, so arrays read back equal the
arrays written bit for bit. Non-finite numbers are rejected (JSON has none).
"""

from __future__ import annotations

from harness.records.log_reader import read_episode, read_episodes
from harness.records.log_schema import (
    CONFIG_METADATA_NAME,
    EPISODE_METADATA_NAME,
    FORMAT_VERSION,
    LIBRARY,
    LIBRARY_PREFIX,
    MESSAGE_ENCODING,
    MJCF_ATTACHMENT_NAME,
    MJCF_MEDIA_TYPE,
    PROFILE,
    READABLE_FORMATS,
    SCHEMA_ENCODING,
    STEP_SCHEMA,
    STEP_SCHEMA_NAME,
    STEP_SCHEMAS,
    STEP_TOPIC,
    LogFormatError,
    encode_metadata,
)
from harness.records.log_writer import (
    EpisodeLogWriter,
    LoggedStep,
    partial_path_for,
    write_episode,
)

__all__ = [
    "CONFIG_METADATA_NAME",
    "EPISODE_METADATA_NAME",
    "FORMAT_VERSION",
    "LIBRARY",
    "LIBRARY_PREFIX",
    "MESSAGE_ENCODING",
    "MJCF_ATTACHMENT_NAME",
    "MJCF_MEDIA_TYPE",
    "PROFILE",
    "READABLE_FORMATS",
    "SCHEMA_ENCODING",
    "STEP_SCHEMA",
    "STEP_SCHEMAS",
    "STEP_SCHEMA_NAME",
    "STEP_TOPIC",
    "EpisodeLogWriter",
    "LogFormatError",
    "LoggedStep",
    "encode_metadata",
    "partial_path_for",
    "read_episode",
    "read_episodes",
    "write_episode",
]
