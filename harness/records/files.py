"""Atomic file writes and the configuration record of a results folder.

Every result file is written under a hidden temporary name in its folder, flushed, synced and
renamed into place, so a crash or a kill never leaves a half-written file under a final name.
A results folder starts with ``config.json``; running again into a folder holding another
configuration is refused with the differences named.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.storage import write_bytes_atomically

CONFIG_FILE_NAME = "config.json"
NOT_IDENTITY_KEYS = frozenset({"created", "versions"})


def write_json_atomically(path: Path | str, content: Any) -> Path:
    """Write ``content`` as indented, key-sorted JSON atomically."""
    text = json.dumps(content, indent=2, sort_keys=True, allow_nan=False) + "\n"
    return write_bytes_atomically(path, text.encode())


def write_npz_atomically(path: Path | str, compressed: bool = True, **arrays: Any) -> Path:
    """Write numpy arrays as one ``.npz`` atomically (compressed by default)."""
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return write_bytes_atomically(path, buffer.getvalue())


def software_versions() -> dict[str, str]:
    """Versions of the packages that determine the results (recorded, not compared)."""
    def get(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"

    return {name: get(name) for name in ("fpilco", "jax", "jaxlib", "mujoco", "dm-control",
                                         "numpy", "scipy")}


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def identity(record: dict[str, Any]) -> dict[str, Any]:
    """The part of a configuration record that decides whether two runs are the same."""
    return {key: value for key, value in record.items() if key not in NOT_IDENTITY_KEYS}


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def differences(found: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    """``"key: <found> here, <expected> asked"`` for every key whose values differ."""
    missing = "<missing>"
    return [
        f"{key}: {_short(found.get(key, missing))} here, {_short(expected.get(key, missing))} "
        "asked"
        for key in sorted(set(found) | set(expected))
        if found.get(key, missing) != expected.get(key, missing)
    ]


def load_or_create_config(out_dir: Path, record: dict[str, Any], kind: str,
                          file_name: str = CONFIG_FILE_NAME,
                          normalise: Callable[[dict[str, Any]], dict[str, Any]] | None = None
                          ) -> dict[str, Any]:
    """The folder's configuration record: the existing ``config.json`` (or ``file_name``) if it
    matches ``record``
    (``created`` and ``versions`` aside), else a new one written atomically. ``normalise``
    maps the existing record before the comparison (e.g. to fill in options added later).

    Raises:
        ValueError: ``out_dir`` is a file, or holds a ``config.json`` of another kind or
            configuration, or one that cannot be read.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir} exists and is not a folder")
    path = out_dir / file_name
    fresh = json.loads(json.dumps({**record, "kind": kind, "created": now_iso()}))
    if not path.exists():
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomically(path, fresh)
        return fresh
    try:
        existing = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not a readable fpilco run configuration: {error}") from error
    if not isinstance(existing, dict) or existing.get("kind") != kind:
        found = existing.get("kind") if isinstance(existing, dict) else None
        raise ValueError(f"{path} is not an fpilco {kind} configuration (kind {found!r}); use "
                         "a new folder")
    compared = existing if normalise is None else normalise(existing)
    changed = differences(identity(compared), identity(fresh))
    if changed:
        raise ValueError(f"{out_dir} already holds a run of another configuration; use a new "
                         "folder or the same arguments. Differences: " + "; ".join(changed))
    return existing
