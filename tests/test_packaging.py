"""A non-editable install ships the MJCF (``pip install .`` must work, not only ``-e``)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Build outputs and environments of the working tree that a build must not see: a stale
# ``build/lib`` would ship modules that no longer exist.
NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info",
                                     "__pycache__", ".pytest_cache", ".ruff_cache", "results")

# One module of every package listed in pyproject.toml's [tool.setuptools] ``packages``.
EXPECTED_MODULES = (
    "fpilco_models/__init__.py",
    "algorithms/__init__.py",
    "algorithms/core/moments.py",
    "algorithms/methods/__init__.py",
    "harness/cli.py",
    "harness/simulation/env.py",
    "harness/records/logs.py",
    "harness/viewing/render.py",
    "harness/runs/simulate.py",
    "harness/report/__init__.py",
    "harness/bench/run.py",
)


def test_wheel_contains_the_model_and_the_packages(tmp_path):
    """Builds offline: no build isolation (an isolated build downloads setuptools and wheel;
    the dev extras install them into the environment) and no package index. The build runs on
    a copy of the sources, so it neither writes ``build/`` into the working tree nor ships what
    an earlier build left there."""
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, ignore=NOT_SOURCES)
    out = tmp_path / "wheels"
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "--quiet", "-w", str(out), str(source)],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, f"pip wheel failed:\n{result.stdout}\n{result.stderr}"
    (wheel,) = out.glob("fpilco-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        entry_points = next(n for n in names if n.endswith("entry_points.txt"))
        entry_text = archive.read(entry_points).decode()
    assert "fpilco_models/cartpole.xml" in names
    missing = [module for module in EXPECTED_MODULES if module not in names]
    assert not missing, f"modules missing from the wheel: {missing}"
    assert not any(name.startswith("tests/") for name in names)
    assert "fpilco = harness.cli:console_main" in entry_text


def test_installed_model_path_points_at_the_shipped_file():
    from fpilco_models import model_path

    path = model_path()
    assert path.name == "cartpole.xml"
    assert "<mujoco" in path.read_text()
