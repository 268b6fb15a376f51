"""Downloading datasets into the data home, sha256-checked, atomically.

``iocgym data download uji [--version 1|2]`` fetches UCI's official archive, checks its
sha256 (v2: the published checksum of the zip and of ``ujipenchars2.txt``; v1: the checksum of
every writer file as published in ``shared/datasets/README.md``), and only then moves the
files into ``<data home>/uji/v<N>/``. A wrong checksum or a truncated transfer leaves nothing
behind and raises a ValueError.
"""

from __future__ import annotations

import hashlib
import io
import numbers
import os
import shutil
import tempfile
import urllib.error
import urllib.request
import zipfile
import zlib
from pathlib import Path

from tqdm.auto import tqdm

from iocgym.datasets._home import data_home

UJI_URLS = {
    1: "https://archive.ics.uci.edu/static/public/160/uji+pen+characters.zip",
    2: "https://archive.ics.uci.edu/static/public/177/uji+pen+characters+version+2.zip",
}
UJI_V2_ZIP_SHA256 = "0881b522911b99d9922820289441b50fd3d307f71cd7f9cc70e86872424a5f90"
UJI_FILE_SHA256 = {
    "ujipenchars2.txt": "cc56f72f8477e763dd06a44746ba05a679e9232468aac93b3a7aad46a0300d61",
    "UJIpenchars-w01": "fdbaac66233c05fbf685a977807ec7555a8753d9c20702b40ac99f3e1fb635f6",
    "UJIpenchars-w02": "d576a82ec0ddd72456051437cd5818e357e00df6f224a78236a10348d1ee9cbd",
    "UJIpenchars-w03": "f4f8ce957dac7f67cda197f2bfa2ef8e8cb7ce8bdfd1f6a298d0f0f9f580e1cc",
    "UJIpenchars-w04": "ff40fe0cfa9b0a1bd5a23971978f71b0b5f212d2bce1662551c651f597996256",
    "UJIpenchars-w05": "6aacaad8bc19efec531ef8cb9cbf93deac4ddc6547a7177f5004bf7430b2e6c7",
    "UJIpenchars-w06": "3a96f361394cb208ac6182bb9c513edca42332473fe71fda8aeb4ebe4ab7e6be",
    "UJIpenchars-w07": "e1e42923f74924b70455803741596bd5e387e60c1e111ff289bc2606bd82f855",
    "UJIpenchars-w08": "b06b620c24df8e25179dac8e65b812086891d0909e767f37e0b0218a8a2f7528",
    "UJIpenchars-w09": "7d7c0d6a77f66f26820605a679adb27e4eeafc93a42f454d9ec1bb50bb381d21",
    "UJIpenchars-w10": "84fbc105f23a11dd5edb819af883be76b09a0ae1535ea04141c20c2b97b27e4e",
    "UJIpenchars-w11": "93d341a429b55936fc975ba9beff9049352563935d16696878e988513fe1a99d",
}


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def fetch(url: str, timeout: float = 60.0, progress: bool = True) -> bytes:
    """Download ``url`` into memory; a short read against Content-Length raises ValueError."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            total = resp.headers.get("Content-Length")
            total = int(total) if total is not None else None
            buf = io.BytesIO()
            with tqdm(total=total, unit="B", unit_scale=True, desc=Path(url).name, disable=not progress) as bar:
                while True:
                    try:
                        chunk = resp.read(1 << 16)
                    except (ConnectionError, OSError) as exc:  # http.client.IncompleteRead included
                        raise ValueError(f"transfer of {url} broke off after {buf.tell()} bytes ({exc})") from exc
                    if not chunk:
                        break
                    buf.write(chunk)
                    bar.update(len(chunk))
    except urllib.error.URLError as exc:
        raise ValueError(f"cannot download {url}: {exc.reason}") from exc
    data = buf.getvalue()
    if total is not None and len(data) != total:
        raise ValueError(f"truncated transfer of {url}: got {len(data)} of {total} bytes")
    return data


def _intact(path: Path, sha256: str | None) -> bool:
    """``path`` is a file with the expected checksum (any file, where none is known)."""
    if not path.is_file():
        return False
    return sha256 is None or sha256_bytes(path.read_bytes()) == sha256


def _install(files: dict[str, bytes], dest: Path) -> None:
    """Write ``files`` into ``dest`` through a temporary sibling folder and renames."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        for name, data in files.items():
            (staging / name).write_bytes(data)
        dest.mkdir(exist_ok=True)
        for name in files:
            os.replace(staging / name, dest / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _extract(archive: bytes, wanted: set[str], url: str) -> dict[str, bytes]:
    try:
        zf = zipfile.ZipFile(io.BytesIO(archive))
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{url} is not a zip archive ({exc})") from exc
    found: dict[str, bytes] = {}
    for info in zf.infolist():
        base = Path(info.filename).name
        if base not in wanted and not base.lower().endswith(".zip"):
            continue
        try:
            data = zf.read(info)
        except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
            raise ValueError(f"{url}: the archive member {info.filename!r} is damaged ({exc}); nothing was installed") from exc
        if base in wanted:
            found[base] = data
        else:  # UCI wraps some archives in another zip
            found.update(_extract(data, wanted - set(found), url))
    return found


def download_uji(
    version: int = 2,
    url: str | None = None,
    dest: str | Path | None = None,
    force: bool = False,
    progress: bool = True,
    archive_sha256: str | None = None,
    file_sha256: dict[str, str] | None = None,
) -> Path:
    """Download UJI Pen Characters ``version`` into ``dest`` (default ``<data home>/uji/v<N>``).

    ``url``, ``archive_sha256`` and ``file_sha256`` override the official address and
    checksums (for a mirror, or a test server). Returns the folder holding the files.
    """
    if isinstance(version, bool) or not isinstance(version, numbers.Integral) or version not in UJI_URLS:
        raise ValueError(f"UJI version must be the integer 1 or 2, got {version!r}")
    dest = Path(dest) if dest is not None else data_home() / "uji" / f"v{version}"
    names = ["ujipenchars2.txt"] if version == 2 else [f"UJIpenchars-w{i:02d}" for i in range(1, 12)]
    checks = file_sha256 or {n: UJI_FILE_SHA256[n] for n in names}
    if not force and all(_intact(dest / n, checks.get(n)) for n in names):
        return dest  # present and checked: a damaged or foreign file is downloaded again
    url = url or UJI_URLS[version]
    archive = fetch(url, progress=progress)
    if archive_sha256 is None and url == UJI_URLS[2]:
        archive_sha256 = UJI_V2_ZIP_SHA256
    if archive_sha256 is not None and sha256_bytes(archive) != archive_sha256:
        raise ValueError(f"sha256 of {url} is {sha256_bytes(archive)}, expected {archive_sha256}; nothing was written")
    files = _extract(archive, set(checks), url)
    missing = sorted(set(checks) - set(files))
    if missing:
        raise ValueError(f"{url} does not contain {', '.join(missing)}; nothing was written")
    for name, data in files.items():
        if sha256_bytes(data) != checks[name]:
            raise ValueError(f"sha256 of {name} in {url} is {sha256_bytes(data)}, expected {checks[name]}; nothing was written")
    _install(files, dest)
    return dest
