"""The data home: where iocgym keeps downloaded datasets and generated caches."""

from __future__ import annotations

import os
import stat
from pathlib import Path


def data_home(create: bool = False) -> Path:
    """``$IOCGYM_DATA`` if set, else ``~/.cache/iocgym``; created on request."""
    env = os.environ.get("IOCGYM_DATA")
    home = Path(env).expanduser() if env else Path.home() / ".cache" / "iocgym"
    if create:
        home.mkdir(parents=True, exist_ok=True)
    return home


def _writable(path: Path) -> bool:
    """Writable by us *and* not marked read-only: root passes ``os.access`` on a ``r-x`` folder,
    but a folder without any write bit is a read-only share that generated files must not enter."""
    mode = path.stat().st_mode
    return os.access(path, os.W_OK) and bool(mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def cache_home(create: bool = False) -> Path:
    """Where generated caches go: the data home if writable, else ``~/.cache/iocgym``.

    CI mounts the shared datasets read-only as the data home; caches then fall back to the
    user cache so a read-only data home never breaks a run.
    """
    home = data_home()
    if home.exists() and not _writable(home):
        home = Path.home() / ".cache" / "iocgym"
    if create:
        home.mkdir(parents=True, exist_ok=True)
    return home
