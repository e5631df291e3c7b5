"""What ``import algorithms`` sets up for the process: the XLA vector width on AVX-512 CPUs."""

from __future__ import annotations

import os

import algorithms


def test_wide_vectors_are_asked_for_only_on_avx512_and_never_over_the_users_flags(monkeypatch):
    monkeypatch.setattr(algorithms, "_cpu_flags", lambda: {"avx2", "avx512f"})
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_ftz=true")
    algorithms._prefer_wide_vectors()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_ftz=true --xla_cpu_prefer_vector_width=512"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_prefer_vector_width=256")
    algorithms._prefer_wide_vectors()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_prefer_vector_width=256"
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(algorithms, "_cpu_flags", lambda: {"avx2", "fma"})
    algorithms._prefer_wide_vectors()
    assert "XLA_FLAGS" not in os.environ

