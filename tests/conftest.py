"""Shared fixtures: a private model cache and a quiet MuJoCo."""

from __future__ import annotations

import os
import warnings

import pytest

os.environ.setdefault("MUJOCO_GL", "disable")
warnings.filterwarnings("ignore", message=".*settotalmass.*")


@pytest.fixture(autouse=True)
def _private_model_cache(tmp_path_factory, monkeypatch):
    """Generated model files go to a per-session folder, never to the user's cache."""
    monkeypatch.setenv("PBVI_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "model-cache"))
