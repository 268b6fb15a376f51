"""The data home: where iocgym keeps downloaded datasets and generated caches."""

from __future__ import annotations

import os
import stat
import secrets
import zipfile
import zlib
from pathlib import Path
from typing import Any, Sequence

import numpy as np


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


def json_default(value: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as Python numbers and lists."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary file in the same folder, flushed to disk,
    then ``os.replace``; a reader never sees a half-written file, and the temporary file is removed
    on failure. The file gets the usual permissions (0666 less the umask), not ``mkstemp``'s 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_npz_atomic(path: str | os.PathLike, **arrays) -> Path:
    """Write ``arrays`` to a compressed ``.npz`` at ``path`` atomically (temporary file, then rename),
    so a reader never sees a half-written file; the temporary file is removed on failure. As for
    :func:`write_bytes_atomic`, the temporary name is unique per call (concurrent writers of one
    path each replace it with a whole file) and the data are flushed to disk before the rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_cache_npz(path: str | os.PathLike, **arrays) -> bool:
    """Best-effort cache write with :func:`save_npz_atomic`: False (nothing written) when the cache
    folder cannot be written, since a missing cache only costs recomputing it next time."""
    try:
        save_npz_atomic(path, **arrays)
    except OSError:
        return False
    return True


def read_cache_npz(path: str | os.PathLike, keys: Sequence[str]) -> tuple[np.ndarray, ...] | None:
    """The arrays ``keys`` of a cached ``.npz``, or None when it is missing, truncated or lacks a key
    (the caller then rebuilds it); a damaged member (bad deflate data or CRC) counts as missing too."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return tuple(f[k] for k in keys)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error):
        return None
