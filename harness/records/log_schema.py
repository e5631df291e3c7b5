"""The MCAP episode log's format: its names, the step messages' JSON Schema, the format
version and the error a bad log raises (the layout: :mod:`harness.records.logs`).

Format 3 adds the optional ``frame_valid`` field (a camera that loses frames,
``harness.simulation.cameras``); format 2 logs, whose schema lacks it, are still read
(:data:`STEP_SCHEMAS` holds both schemas) and have no frame validity.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import jsonschema
from mcap.writer import LIBRARY_IDENTIFIER as MCAP_LIBRARY_IDENTIFIER

from harness.records.episode import STATE_DIM

FORMAT_VERSION = 3
# The formats this version reads: format 1 logs lack the final state (simulate them again).
READABLE_FORMATS = (2, 3)
PROFILE = "fpilco"
LIBRARY_PREFIX = "fpilco/"
STEP_TOPIC = "/cartpole/step"
STEP_SCHEMA_NAME = "fpilco.CartpoleStep"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
CONFIG_METADATA_NAME = "fpilco.config"
EPISODE_METADATA_NAME = "fpilco.episode"
MJCF_ATTACHMENT_NAME = "cartpole.xml"
MJCF_MEDIA_TYPE = "application/xml"

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary_start, offset_start, crc
_NANOSECONDS_PER_SECOND = 1_000_000_000


def _fpilco_version() -> str:
    try:
        return version("fpilco")
    except PackageNotFoundError:
        return "0+unknown"


LIBRARY = f"{LIBRARY_PREFIX}{_fpilco_version()} ({MCAP_LIBRARY_IDENTIFIER})"


def _number_array(size: int, description: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": "number"},
        "minItems": size,
        "maxItems": size,
        "description": description,
    }


_STEP_SCHEMA_2: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": STEP_SCHEMA_NAME,
    "description": "One state x_t of the noisy cartpole (state order "
    "[x_c, theta, xdot_c, thetadot]) and the action taken from it (none after the last).",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "description": "Simulated time of the step",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
            "required": ["sec", "nsec"],
            "additionalProperties": False,
        },
        "time_ns": {"type": "integer", "minimum": 0, "description": "Simulated time (ns)"},
        "step": {"type": "integer", "minimum": 0, "description": "Control step index t"},
        "episode": {"type": "integer", "minimum": 0, "description": "Episode index in the run"},
        "latent_state": _number_array(STATE_DIM, "Noise-free state x_t"),
        "observation": _number_array(STATE_DIM, "Noisy observation z_t = x_t + eps_t"),
        "action": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 1,
            "description": "Force applied from t to t+1 (N), after clipping; absent in the "
            "last message",
        },
        "cost": {"type": "number", "description": "Saturating cost c(x_t)"},
        "belief_mean": _number_array(STATE_DIM, "Filter mean m_{t|t}"),
        "belief_cov": _number_array(
            STATE_DIM * STATE_DIM, "Filter covariance V_{t|t}, 4x4 row-major"
        ),
    },
    "required": [
        "timestamp", "time_ns", "step", "episode", "latent_state", "observation", "cost",
    ],
    "dependentRequired": {"belief_mean": ["belief_cov"], "belief_cov": ["belief_mean"]},
    "additionalProperties": False,
}
STEP_SCHEMA: dict[str, Any] = {
    **_STEP_SCHEMA_2,
    "properties": {
        **_STEP_SCHEMA_2["properties"],
        "frame_valid": {
            "type": "boolean",
            "description": "Whether the camera delivered frame t (present only for cameras "
            "that lose frames): false means lost, and the observation repeats the last "
            "delivered reading",
        },
    },
}
# The step schema of each readable format, and a validator of each.
STEP_SCHEMAS: dict[int, dict[str, Any]] = {2: _STEP_SCHEMA_2, 3: STEP_SCHEMA}
_SCHEMA_BYTES = json.dumps(STEP_SCHEMA, indent=2, sort_keys=True).encode()
_STEP_VALIDATORS = {version: jsonschema.Draft202012Validator(schema)
                    for version, schema in STEP_SCHEMAS.items()}


class LogFormatError(ValueError):
    """A file is not a complete fpilco episode log (foreign, truncated or inconsistent)."""

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


def encode_metadata(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: strings are kept, anything else is JSON-encoded.

    Keys come out sorted, so equal configurations give byte-identical records.
    """
    for key in values:
        if not isinstance(key, str):
            raise ValueError(f"metadata keys must be strings, got {key!r}")
    return {
        key: value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        for key, value in sorted(values.items())
    }
