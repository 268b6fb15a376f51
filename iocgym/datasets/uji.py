"""UJI Pen Characters loaders (Llorens et al., LREC 2008): version 1 and version 2 files.

Both are read from their original text formats (see ``shared/datasets/README.md``):

- v1: 11 files ``UJIpenchars-wNN``, UNIPEN-like: ``.SEGMENT CHARACTER i[-j] ? "label"``
  claims the next stroke(s); each stroke is ``.PEN_DOWN``, point lines ``x y``, ``.PEN_UP``.
  Every file holds session 1 (62 samples in ``.LEXICON`` order), then session 2.
- v2: ``ujipenchars2.txt``: ``WORD <char> <trn|tst>_<UJI|UPV>_W<NN>-<session>``, then
  ``NUMSTROKES n`` and n lines ``POINTS k # x1 y1 ... xk yk``.

Coordinates are tablet units (100 per mm) with y growing downward; the loaders flip y so it
points up. A truncated or corrupt file raises a ValueError naming the file and line.
"""

from __future__ import annotations

import hashlib
import numbers
import re
from pathlib import Path
from typing import Iterable

import numpy as np

from iocgym.datasets._home import data_home
from iocgym.datasets.trajectories import Character

V1_FILES = tuple(f"UJIpenchars-w{i:02d}" for i in range(1, 12))
V2_FILE = "ujipenchars2.txt"
_SEGMENT = re.compile(r'^\.SEGMENT\s+CHARACTER\s+(\d+)(?:-(\d+))?\s+\?\s+"(.*)"\s*$')
_LEXICON_LABEL = re.compile(r'"([^"]*)"')
_WORD = re.compile(r"^WORD\s+(\S+)\s+(trn|tst)_(UJI|UPV)_W(\d+)-(\d+)\s*$")


def uji_dir(version: int, root: str | Path | None = None) -> Path:
    """Where UJI ``version`` is looked for: ``root`` or ``<data home>/uji/v<version>``."""
    if isinstance(version, bool) or not isinstance(version, numbers.Integral) or version not in (1, 2):
        raise ValueError(f"UJI version must be the integer 1 or 2, got {version!r}")
    return Path(root) if root is not None else data_home() / "uji" / f"v{version}"


def parse_v1(path: str | Path) -> list[Character]:
    """Parse one v1 writer file into its characters (124 for an original file).

    The file's ``.LEXICON`` line fixes what it must hold: two sessions of one sample per
    label, each in ``.LEXICON`` order; an empty, truncated or foreign file (no segment, no
    ``.LEXICON``, or another number or order of segments) raises a ValueError naming it.
    """
    path = Path(path)
    writer = re.sub(r"^UJIpenchars-", "", path.name)
    strokes: list[np.ndarray] = []
    segments: list[tuple[int, int, str, int]] = []
    current: list[tuple[int, int]] | None = None
    lexicon: list[str] | None = None
    with open(path, encoding="ascii", errors="strict") as fh:
        try:
            lines = fh.read().splitlines()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not an ASCII UJI v1 file ({exc})") from exc
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        where = f"{path}, line {lineno}"
        if line.startswith(".SEGMENT"):
            m = _SEGMENT.match(line)
            if not m:
                raise ValueError(f"{where}: malformed .SEGMENT line {raw!r}")
            first = int(m.group(1))
            last = int(m.group(2)) if m.group(2) else first
            segments.append((first, last, m.group(3), lineno))
        elif line == ".PEN_DOWN":
            if current is not None:
                raise ValueError(f"{where}: .PEN_DOWN inside an open stroke")
            current = []
        elif line == ".PEN_UP":
            if current is None:
                raise ValueError(f"{where}: .PEN_UP without .PEN_DOWN")
            if not current:
                raise ValueError(f"{where}: empty stroke")
            strokes.append(np.array(current, dtype=np.float64))
            current = None
        elif line.startswith(".LEXICON"):
            if lexicon is not None:
                raise ValueError(f"{where}: a second .LEXICON line")
            lexicon = _LEXICON_LABEL.findall(line)
            if not lexicon:
                raise ValueError(f"{where}: .LEXICON line without any quoted label: {raw!r}")
        elif line.startswith("."):
            continue  # .COMMENT, .HIERARCHY, .DT
        else:
            parts = line.split()
            if current is None or len(parts) != 2:
                raise ValueError(f"{where}: expected a point 'x y' inside a stroke, got {raw!r}")
            try:
                current.append((int(parts[0]), int(parts[1])))
            except ValueError as exc:
                raise ValueError(f"{where}: non-integer coordinate in {raw!r}") from exc
    if current is not None:
        raise ValueError(f"{path}, line {len(lines)}: file ends inside a stroke (truncated?)")
    if not segments:
        raise ValueError(f"{path}: no .SEGMENT line, so no character (empty or truncated file?)")
    if lexicon is None:
        raise ValueError(f"{path}: no .LEXICON line (not a UJI v1 writer file?)")
    if len(segments) != 2 * len(lexicon):
        raise ValueError(f"{path}: {len(segments)} segments, but its .LEXICON of {len(lexicon)} labels implies "
                         f"{2 * len(lexicon)} (two sessions; truncated file?)")
    for k, (_, _, label, lineno) in enumerate(segments):
        if label != lexicon[k % len(lexicon)]:
            raise ValueError(f"{path}, line {lineno}: segment {k} is labelled {label!r}, but .LEXICON order "
                             f"expects {lexicon[k % len(lexicon)]!r}")
    chars: list[Character] = []
    expected = 0
    n_per_session = len(segments) // 2 if len(segments) >= 2 else len(segments)
    for k, (first, last, label, lineno) in enumerate(segments):
        if first != expected or last < first:
            raise ValueError(f"{path}, line {lineno}: segment claims strokes {first}-{last}, expected to start at {expected}")
        if last >= len(strokes):
            raise ValueError(f"{path}, line {lineno}: segment claims stroke {last} but the file has {len(strokes)} (truncated?)")
        expected = last + 1
        pts = [np.column_stack([s[:, 0], -s[:, 1]]) for s in strokes[first:last + 1]]
        session = 1 if k < n_per_session else 2
        chars.append(Character(label=label, writer=writer, session=session, strokes=pts))
    if expected != len(strokes):
        raise ValueError(f"{path}: {len(strokes) - expected} stroke(s) after the last segment belong to no character")
    return chars


def parse_v2(path: str | Path) -> list[Character]:
    """Parse ``ujipenchars2.txt`` (UTF-8 or Latin-1) into its characters."""
    path = Path(path)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    lines = text.splitlines()
    chars: list[Character] = []
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if not line or line.startswith("//"):
            continue
        where = f"{path}, line {i}"
        m = _WORD.match(line)
        if not m:
            raise ValueError(f"{where}: expected 'WORD <char> <trn|tst>_<UJI|UPV>_W<NN>-<session>', got {line!r}")
        label, split, group, wnum, session = m.groups()
        if i >= len(lines) or not lines[i].strip().startswith("NUMSTROKES"):
            raise ValueError(f"{path}, line {i + 1}: expected NUMSTROKES after WORD (truncated?)")
        try:
            n_strokes = int(lines[i].split()[1])
        except (IndexError, ValueError) as exc:
            raise ValueError(f"{path}, line {i + 1}: malformed NUMSTROKES line {lines[i]!r}") from exc
        if n_strokes < 1:
            raise ValueError(f"{path}, line {i + 1}: NUMSTROKES must be >= 1, got {lines[i].strip()!r}")
        i += 1
        strokes = []
        for _ in range(n_strokes):
            if i >= len(lines):
                raise ValueError(f"{path}, line {i}: file ends before all {n_strokes} strokes (truncated?)")
            strokes.append(_parse_points(lines[i], f"{path}, line {i + 1}"))
            i += 1
        chars.append(Character(label=label, writer=f"{group}_W{wnum}", session=int(session), strokes=strokes, split=split))
    return chars


def _parse_points(line: str, where: str) -> np.ndarray:
    head, sep, tail = line.partition("#")
    parts = head.split()
    if not sep or len(parts) != 2 or parts[0] != "POINTS":
        raise ValueError(f"{where}: expected 'POINTS k # x1 y1 ...', got {line.strip()!r}")
    try:
        k = int(parts[1])
        values = np.array([int(v) for v in tail.split()], dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{where}: non-integer value in POINTS line") from exc
    if k < 1 or values.size != 2 * k:
        raise ValueError(f"{where}: POINTS announces {k} points but has {values.size} numbers")
    pts = values.reshape(k, 2)
    pts[:, 1] *= -1.0
    return pts


def _v1_files(folder: Path) -> list[Path]:
    files = [folder / f for f in V1_FILES]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise FileNotFoundError(
            f"UJI v1 files missing in {folder}: {', '.join(missing)}; run 'iocgym data download uji --version 1' "
            "or set IOCGYM_DATA"
        )
    return files


def v1_digest(root: str | Path | None = None) -> str:
    """SHA-256 (hex) of the 11 UJI v1 files' contents in order: what a set derived from them
    was made of (the image-motion cache keys on it), wherever the files lie."""
    h = hashlib.sha256()
    for f in _v1_files(uji_dir(1, root)):
        data = f.read_bytes()
        h.update(f"{f.name}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()


def load_uji(
    version: int = 1,
    root: str | Path | None = None,
    writers: Iterable[str] | None = None,
    labels: Iterable[str] | None = None,
) -> list[Character]:
    """Load UJI Pen Characters as :class:`Character` objects (y pointing up).

    Args:
        version: 1 (the 11 ``UJIpenchars-wNN`` files) or 2 (``ujipenchars2.txt``).
        root: the folder holding the files; default ``<data home>/uji/v<version>``
            (``iocgym data download uji`` puts them there).
        writers: keep only these writers (``"w01"`` for v1, ``"UJI_W01"`` for v2).
        labels: keep only these characters; an unknown one raises a ValueError listing those
            that exist.
    """
    folder = uji_dir(version, root)
    if version == 1:
        chars = [c for f in _v1_files(folder) for c in parse_v1(f)]
    else:
        path = folder / V2_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found; run 'iocgym data download uji --version 2' or set IOCGYM_DATA")
        chars = parse_v2(path)
    for name, value in (("writers", writers), ("labels", labels)):
        if isinstance(value, (str, bytes)):
            raise ValueError(f"{name} must be a list of names (e.g. [{value!r}]), not one string")
    if writers is not None:
        wanted = set(writers)
        known = {c.writer for c in chars}
        unknown = sorted(wanted - known)
        if unknown:
            raise ValueError(f"unknown UJI v{version} writer(s) {unknown}; available: {', '.join(sorted(known))}")
        chars = [c for c in chars if c.writer in wanted]
    if labels is not None:
        wanted = set(labels)
        known = {c.label for c in chars}
        unknown = sorted(wanted - known)
        if unknown:
            raise ValueError(f"unknown UJI v{version} character(s) {unknown}; available: {' '.join(sorted(known))}")
        chars = [c for c in chars if c.label in wanted]
    return chars
