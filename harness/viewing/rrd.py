"""The rerun CLI that ships with rerun-sdk, and ``.rrd`` merging with it: rerun's file sink
writes one recording per file, and its reader rejects concatenated ``.rrd`` files."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Sequence
from pathlib import Path

import rerun_cli as rerun_cli_package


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
