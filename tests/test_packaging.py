"""A non-editable install ships the MJCF (``pip install .`` must work, not only ``-e``)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_contains_the_model_and_the_packages(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path),
         str(ROOT)],
        check=True, capture_output=True, timeout=300,
    )
    (wheel,) = tmp_path.glob("fpilco-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "fpilco_models/cartpole.xml" in names
    for module in ("harness/env.py", "harness/cli.py", "algorithms/core/moments.py"):
        assert module in names
    assert not any(name.startswith("tests/") for name in names)
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "fpilco = harness.cli:console_main" in zipfile.ZipFile(wheel).read(entry_points).decode()


def test_installed_model_path_points_at_the_shipped_file():
    from fpilco_models import model_path

    path = model_path()
    assert path.name == "cartpole.xml"
    assert "<mujoco" in path.read_text()
