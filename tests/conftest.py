"""Shared test setup: the datasets folder and headless rendering."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

_SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"
if "IOCGYM_DATA" not in os.environ and _SHARED.is_dir():
    os.environ["IOCGYM_DATA"] = str(_SHARED)


@pytest.fixture(scope="session")
def uji_v1_dir() -> Path:
    """The folder holding the 11 UJI v1 files (skips the test when the data is absent)."""
    folder = Path(os.environ.get("IOCGYM_DATA", str(_SHARED))) / "uji" / "v1"
    if not (folder / "UJIpenchars-w01").is_file():
        pytest.skip(f"UJI v1 not found in {folder}; set IOCGYM_DATA")
    return folder
