"""The downloader against a real HTTP server on 127.0.0.1."""

import hashlib
import http.server
import io
import re
import threading
import zipfile

import pytest

from iocgym.datasets.download import download_uji


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in files.items():
            zf.writestr(f"uji/{name}", data)
    return buf.getvalue()


PAYLOAD = b"WORD a trn_UJI_W01-01\n  NUMSTROKES 1\n  POINTS 2 # 1 2 3 4\n"
ARCHIVE = _zip({"ujipenchars2.txt": PAYLOAD, "README": b"x"})


class _Handler(http.server.BaseHTTPRequestHandler):
    def do_GET(self):  # noqa: N802
        if self.path == "/good.zip":
            body, length = ARCHIVE, len(ARCHIVE)
        elif self.path == "/truncated.zip":
            body, length = ARCHIVE[: len(ARCHIVE) // 2], len(ARCHIVE)
        else:
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", "application/zip")
        self.send_header("Content-Length", str(length))
        self.end_headers()
        self.wfile.write(body)
        self.wfile.flush()
        self.close_connection = True

    def log_message(self, *args):  # keep the test output free of access logs
        pass


@pytest.fixture()
def server():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def _checks(data: bytes = PAYLOAD) -> dict:
    return {"file_sha256": {"ujipenchars2.txt": hashlib.sha256(data).hexdigest()},
            "archive_sha256": hashlib.sha256(ARCHIVE).hexdigest()}


def test_good_file_is_installed(server, tmp_path):
    dest = download_uji(2, url=f"{server}/good.zip", dest=tmp_path / "v2", progress=False, **_checks())
    assert (dest / "ujipenchars2.txt").read_bytes() == PAYLOAD
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v2"]  # no staging folder left
    # a second call finds the files and does not download again (the server is not asked)
    again = download_uji(2, url=f"{server}/missing.zip", dest=dest, progress=False, **_checks())
    assert again == dest


def test_wrong_checksum_writes_nothing(server, tmp_path):
    with pytest.raises(ValueError, match="sha256 of .*expected 0+; nothing was written"):
        download_uji(2, url=f"{server}/good.zip", dest=tmp_path / "v2", progress=False,
                     archive_sha256="0" * 64, file_sha256=_checks()["file_sha256"])
    with pytest.raises(ValueError, match="sha256 of ujipenchars2.txt"):
        download_uji(2, url=f"{server}/good.zip", dest=tmp_path / "v2", progress=False,
                     file_sha256={"ujipenchars2.txt": "f" * 64})
    assert list(tmp_path.iterdir()) == []


def test_truncated_transfer_is_detected(server, tmp_path):
    with pytest.raises(ValueError) as info:
        download_uji(2, url=f"{server}/truncated.zip", dest=tmp_path / "v2", progress=False, **_checks())
    message = str(info.value).replace(f"{server}/truncated.zip", "URL")  # the URL itself says "truncated"
    assert re.search("truncated|broke off", message), message
    assert list(tmp_path.iterdir()) == []


def test_unreachable_server_is_a_clear_error(server, tmp_path):
    with pytest.raises(ValueError, match="cannot download"):
        download_uji(2, url=f"{server}/nothing-here.zip", dest=tmp_path / "v2", progress=False, **_checks())


def test_a_damaged_file_already_there_is_downloaded_again(server, tmp_path):
    dest = tmp_path / "v2"
    dest.mkdir()
    (dest / "ujipenchars2.txt").write_bytes(b"garbage")
    download_uji(2, url=f"{server}/good.zip", dest=dest, progress=False, **_checks())
    assert (dest / "ujipenchars2.txt").read_bytes() == PAYLOAD


@pytest.mark.parametrize("version", [2.0, True, "2", 3])
def test_version_must_be_the_integer_1_or_2(version, tmp_path):
    with pytest.raises(ValueError, match="UJI version must be the integer 1 or 2"):
        download_uji(version, dest=tmp_path / "v", progress=False)


def _damaged_archive() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("uji/ujipenchars2.txt", PAYLOAD * 200)
    raw = bytearray(buf.getvalue())
    raw[60] ^= 0xFF  # in the member's deflate data (the local header is 30 + name bytes)
    raw[61] ^= 0x5A
    return bytes(raw)


def test_a_damaged_archive_member_is_a_clear_error(tmp_path):
    """No archive checksum (UJI v1 has only per-file ones): the damaged member is named."""
    archive = tmp_path / "damaged.zip"
    archive.write_bytes(_damaged_archive())
    with pytest.raises(ValueError, match="archive member 'uji/ujipenchars2.txt' is damaged"):
        download_uji(2, url=archive.as_uri(), dest=tmp_path / "v2", progress=False,
                     file_sha256={"ujipenchars2.txt": hashlib.sha256(PAYLOAD * 200).hexdigest()})
    assert not (tmp_path / "v2").exists()


def test_a_short_transfer_is_reported_with_its_byte_counts(server, tmp_path):
    """No archive checksum to fall back on: the Content-Length check itself must catch the short read."""
    from iocgym.datasets.download import fetch

    n = len(ARCHIVE)
    with pytest.raises(ValueError, match=rf"truncated transfer of .*: got {n // 2} of {n} bytes"):
        fetch(f"{server}/truncated.zip", progress=False)
    with pytest.raises(ValueError, match=rf"got {n // 2} of {n} bytes"):
        download_uji(2, url=f"{server}/truncated.zip", dest=tmp_path / "v2", progress=False,
                     file_sha256=_checks()["file_sha256"])
    assert list(tmp_path.iterdir()) == []


def test_a_file_inside_a_zip_inside_the_archive_is_found(tmp_path):
    inner = _zip({"ujipenchars2.txt": PAYLOAD})
    outer = io.BytesIO()
    with zipfile.ZipFile(outer, "w") as zf:
        zf.writestr("wrapped/uji+pen+characters+version+2.zip", inner)
        zf.writestr("wrapped/README", b"x")
    archive = tmp_path / "outer.zip"
    archive.write_bytes(outer.getvalue())
    dest = download_uji(2, url=archive.as_uri(), dest=tmp_path / "v2", progress=False, **{
        "file_sha256": _checks()["file_sha256"], "archive_sha256": hashlib.sha256(outer.getvalue()).hexdigest()})
    assert (dest / "ujipenchars2.txt").read_bytes() == PAYLOAD


def test_the_published_v1_checksums_are_those_of_the_real_files(uji_v1_dir, tmp_path):
    """The table in download.py against sha256 of the files themselves and the datasets README's table,
    then a v1 install from an archive of the real files with the built-in checksums."""
    import re

    from iocgym.datasets.download import UJI_FILE_SHA256

    names = [f"UJIpenchars-w{i:02d}" for i in range(1, 12)]
    real = {n: hashlib.sha256((uji_v1_dir / n).read_bytes()).hexdigest() for n in names}
    assert {n: UJI_FILE_SHA256[n] for n in names} == real
    readme = uji_v1_dir.parents[1] / "README.md"
    if readme.is_file():
        table = dict(re.findall(r"`datasets/uji/v1/(UJIpenchars-w\d\d)` \| \d+ \| `([0-9a-f]{64})`", readme.read_text()))
        assert table == real
    archive = tmp_path / "uji+pen+characters.zip"
    archive.write_bytes(_zip({n: (uji_v1_dir / n).read_bytes() for n in names}))
    dest = download_uji(1, url=archive.as_uri(), dest=tmp_path / "v1", progress=False)
    assert sorted(p.name for p in dest.iterdir()) == names
    assert all(hashlib.sha256((dest / n).read_bytes()).hexdigest() == real[n] for n in names)


def test_force_downloads_again_even_when_the_files_are_intact(server, tmp_path):
    dest = download_uji(2, url=f"{server}/good.zip", dest=tmp_path / "v2", progress=False, **_checks())
    assert download_uji(2, url=f"{server}/missing.zip", dest=dest, progress=False, **_checks()) == dest
    with pytest.raises(ValueError, match="cannot download"):  # force: the server is asked, and says 404
        download_uji(2, url=f"{server}/missing.zip", dest=dest, progress=False, force=True, **_checks())
    assert (dest / "ujipenchars2.txt").read_bytes() == PAYLOAD  # a failed forced download keeps the files
