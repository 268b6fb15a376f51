"""The data home and the cache home (iocgym.datasets._home)."""

from __future__ import annotations

from pathlib import Path

import pytest

from iocgym.datasets import cache_home, data_home


def test_data_home_follows_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("IOCGYM_DATA", str(tmp_path / "d"))
    assert data_home() == tmp_path / "d"
    assert not (tmp_path / "d").exists()
    assert data_home(create=True).is_dir()


def test_cache_home_is_the_data_home_when_writable(tmp_path, monkeypatch):
    monkeypatch.setenv("IOCGYM_DATA", str(tmp_path))
    assert cache_home() == tmp_path


def test_cache_home_avoids_a_read_only_share(tmp_path, monkeypatch):
    # A folder with no write bit is a read-only share (CI mounts the datasets so); even root,
    # whom os.access lets write anywhere, must not put generated caches into it.
    share = tmp_path / "share"
    share.mkdir()
    share.chmod(0o555)
    monkeypatch.setenv("IOCGYM_DATA", str(share))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    try:
        assert cache_home() == Path(tmp_path / "home") / ".cache" / "iocgym"
    finally:
        share.chmod(0o755)


def test_npz_cache_round_trip_and_damage(tmp_path):
    import numpy as np

    from iocgym.datasets._home import read_cache_npz, write_cache_npz

    path = tmp_path / "c" / "x.npz"
    assert read_cache_npz(path, ("a",)) is None  # missing
    assert write_cache_npz(path, a=np.arange(3), b=np.ones(2))
    a, b = read_cache_npz(path, ("a", "b"))
    np.testing.assert_array_equal(a, [0, 1, 2])
    assert read_cache_npz(path, ("a", "nope")) is None  # a key it lacks
    path.write_bytes(path.read_bytes()[:20])  # truncated
    assert read_cache_npz(path, ("a",)) is None
    assert list(path.parent.glob(".*tmp*")) == []  # no temporary file left behind
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert write_cache_npz(blocker / "x.npz", a=np.arange(3)) is False  # unwritable: nothing, no error


def test_atomic_writes_get_the_usual_permissions_and_leave_no_temporary_file(tmp_path):
    import os

    from iocgym.benchmarks.common import atomic_write_csv
    from iocgym.datasets._home import save_npz_atomic, write_bytes_atomic

    umask = os.umask(0o022)
    try:
        write_bytes_atomic(tmp_path / "a.bin", b"abc")
        atomic_write_csv(tmp_path / "t.csv", [{"x": 1}], ["x"])
        save_npz_atomic(tmp_path / "c.npz", x=[1.0])
        write_bytes_atomic(tmp_path / "a.bin", b"new")  # replacing an existing file
    finally:
        os.umask(umask)
    for name in ("a.bin", "t.csv", "c.npz"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name  # as open() would make it (mkstemp: 0600)
    assert (tmp_path / "a.bin").read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "c.npz", "t.csv"]


def test_a_cache_with_damaged_compressed_data_counts_as_missing(tmp_path):
    import zipfile
    import zlib

    import numpy as np

    from iocgym.datasets._home import read_cache_npz

    path = tmp_path / "c.npz"
    np.savez_compressed(path, a=np.random.default_rng(0).random(20_000))
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # inside the deflate stream of "a"
    raw[len(raw) // 2 + 1] ^= 0x5A
    path.write_bytes(bytes(raw))
    with pytest.raises((zlib.error, zipfile.BadZipFile)):  # what np.load itself raises here
        with np.load(path) as f:
            f["a"]
    assert read_cache_npz(path, ("a",)) is None


def test_concurrent_writers_of_one_npz_each_leave_a_whole_file(tmp_path):
    """Each writer has its own temporary file (they had shared one per process: a corrupt zip)."""
    import threading

    import numpy as np

    from iocgym.datasets._home import save_npz_atomic

    path = tmp_path / "c.npz"
    big = np.random.default_rng(0).random(200_000)
    errors: list[BaseException] = []

    def write(i: int) -> None:
        try:
            save_npz_atomic(path, a=big * i, i=np.array(i))
        except BaseException as exc:  # pragma: no cover - the failure this test is about
            errors.append(exc)

    for _ in range(3):
        threads = [threading.Thread(target=write, args=(i,)) for i in range(1, 5)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        with np.load(path) as f:
            i = int(f["i"])
            np.testing.assert_array_equal(f["a"], big * i)  # whole, and one writer's
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.npz"]


def test_a_write_that_fails_midway_leaves_the_old_file_whole_and_no_temporary(tmp_path, monkeypatch):
    """Atomic means: until the rename, readers see the previous file; a failure removes the partial one."""
    import numpy as np

    from iocgym.datasets._home import read_cache_npz, save_npz_atomic, write_bytes_atomic

    path = tmp_path / "c.npz"
    save_npz_atomic(path, a=np.arange(5))
    before = path.read_bytes()

    def broken(fh, **arrays):
        fh.write(b"PK\x03\x04 half of a zip")
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        save_npz_atomic(path, a=np.arange(7))
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["c.npz"]
    np.testing.assert_array_equal(read_cache_npz(path, ("a",))[0], np.arange(5))
    raw = tmp_path / "r.bin"
    write_bytes_atomic(raw, b"old")
    with pytest.raises(TypeError):
        write_bytes_atomic(raw, 12345)  # not bytes: the write itself fails
    assert raw.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["c.npz", "r.bin"]


def test_atomic_writes_reach_the_disk_before_the_rename(tmp_path, monkeypatch):
    import os

    import numpy as np

    from iocgym.datasets._home import save_npz_atomic, write_bytes_atomic

    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(("replace", Path(a).parent == Path(b).parent,
                                                                    Path(a) != Path(b))), real_replace(a, b))[1])
    save_npz_atomic(tmp_path / "c.npz", a=np.arange(3))
    write_bytes_atomic(tmp_path / "b.bin", b"x")
    # each: flushed, then renamed from a different name in the same folder (a rename is atomic only there)
    assert events == ["fsync", ("replace", True, True)] * 2
