"""The data home: where iocgym keeps downloaded datasets and generated caches."""

from __future__ import annotations

import os
from pathlib import Path


def data_home(create: bool = False) -> Path:
    """``$IOCGYM_DATA`` if set, else ``~/.cache/iocgym``; created on request."""
    env = os.environ.get("IOCGYM_DATA")
    home = Path(env).expanduser() if env else Path.home() / ".cache" / "iocgym"
    if create:
        home.mkdir(parents=True, exist_ok=True)
    return home


def cache_home(create: bool = False) -> Path:
    """Where generated caches go: the data home if writable, else ``~/.cache/iocgym``.

    CI mounts the shared datasets read-only as the data home; caches then fall back to the
    user cache so a read-only data home never breaks a run.
    """
    home = data_home()
    if home.exists() and not os.access(home, os.W_OK):
        home = Path.home() / ".cache" / "iocgym"
    if create:
        home.mkdir(parents=True, exist_ok=True)
    return home
