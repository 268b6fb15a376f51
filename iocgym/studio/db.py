"""SQLite storage of the studio's human-likeness study (thesis 4.7.2.2).

One embedded database file holds the study configuration, the stimuli with their answer key,
the participants (token, randomized order, progress, demographics) and their responses. It is
opened in WAL mode with ``synchronous=FULL``: every submitted answer is committed to disk in
its own transaction before the server replies, so a crash of the server (or of the machine)
loses no answer it acknowledged. Writers take the database lock up front (``BEGIN
IMMEDIATE``), so the read-check-write of an answer is atomic across threads and processes.

Each thread uses its own connection (kept open), so the module is safe to use from the threads
of a WSGI server without sharing connection objects.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from iocgym.datasets import cache_home

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS studies (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    config TEXT NOT NULL,
    created REAL NOT NULL,
    active INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS stimuli (
    study_id INTEGER NOT NULL REFERENCES studies(id),
    item INTEGER NOT NULL,
    slot INTEGER NOT NULL,
    character TEXT NOT NULL,
    source TEXT NOT NULL CHECK (source IN ('human', 'synthetic')),
    model TEXT,
    origin TEXT NOT NULL,
    payload TEXT NOT NULL,
    PRIMARY KEY (study_id, item, slot)
);
CREATE TABLE IF NOT EXISTS participants (
    token TEXT PRIMARY KEY,
    study_id INTEGER NOT NULL REFERENCES studies(id),
    created REAL NOT NULL,
    plan TEXT NOT NULL,
    position INTEGER NOT NULL DEFAULT 0,
    demographics TEXT,
    finished REAL
);
CREATE TABLE IF NOT EXISTS responses (
    token TEXT NOT NULL REFERENCES participants(token),
    position INTEGER NOT NULL,
    item INTEGER NOT NULL,
    character TEXT NOT NULL,
    model TEXT NOT NULL,
    choice INTEGER NOT NULL,
    chosen_slot INTEGER NOT NULL,
    correct INTEGER NOT NULL CHECK (correct IN (0, 1)),
    confidence INTEGER NOT NULL CHECK (confidence BETWEEN 1 AND 5),
    answered REAL NOT NULL,
    PRIMARY KEY (token, position)
);
CREATE INDEX IF NOT EXISTS responses_item ON responses(item);
"""


def default_db_path() -> Path:
    """``<cache home>/studio/studio.sqlite`` (the data home unless it is read-only)."""
    return cache_home() / "studio" / "studio.sqlite"


def connect(path: str | Path, timeout: float = 30.0, read_only: bool = False) -> sqlite3.Connection:
    """Open ``path`` in WAL mode with ``synchronous=FULL`` and foreign keys on.

    ``isolation_level=None`` leaves transactions to :func:`transaction` (explicit ``BEGIN``).
    ``read_only``: a ``mode=ro`` connection that leaves the file's journal mode as it is.
    """
    target, uri = (f"{Path(path).resolve().as_uri()}?mode=ro", True) if read_only else (str(path), False)
    con = sqlite3.connect(target, uri=uri, timeout=timeout, isolation_level=None, check_same_thread=False)
    con.row_factory = sqlite3.Row
    con.execute(f"PRAGMA busy_timeout = {int(timeout * 1000)}")
    if read_only:
        return con
    mode = con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
    if str(mode).lower() != "wal" and str(path) != ":memory:":
        con.close()
        raise ValueError(f"could not switch {path} to WAL journaling (got {mode!r})")
    con.execute("PRAGMA synchronous = FULL")
    con.execute("PRAGMA foreign_keys = ON")
    return con


@contextmanager
def transaction(con: sqlite3.Connection, immediate: bool = True) -> Iterator[sqlite3.Connection]:
    """``BEGIN IMMEDIATE`` ... ``COMMIT``, rolled back on any exception."""
    con.execute("BEGIN IMMEDIATE" if immediate else "BEGIN")
    try:
        yield con
    except BaseException:
        con.execute("ROLLBACK")
        raise
    else:
        con.execute("COMMIT")


def _check_studio_file(path: Path) -> None:
    """Refuse, before anything writes to it, a file that is not a studio database.

    An empty or missing file becomes one; an existing file is read (read-only) first, so a
    corrupt file or another application's SQLite database gets a ValueError and is left as it was
    (opening it for the studio would switch it to WAL and add the studio's tables).
    """
    if not path.is_file() or path.stat().st_size == 0:
        return
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            tables = {row[0] for row in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise ValueError(f"{path} is not an SQLite database ({exc}); nothing was changed") from None
    if tables and "meta" not in tables:
        raise ValueError(f"{path} is an SQLite database of something else (tables {sorted(tables)}), not a studio "
                         "database; nothing was changed")


class StudioDB:
    """The studio database at ``path`` (created with its schema on first use).

    Every thread gets its own connection, so one instance is shared by all server threads.

    ``read_only=True`` (for analysis) opens an existing studio database without writing to it:
    no schema, no journal-mode switch; a write raises ``sqlite3.OperationalError``.

    Raises:
        ValueError: ``path`` exists but is not a studio database (corrupt, or another
            application's SQLite file); the file is not touched.
    """

    def __init__(self, path: str | Path | None = None, read_only: bool = False) -> None:
        self.path = Path(path) if path is not None else default_db_path()
        if str(self.path) == ":memory:":
            raise ValueError("the studio database must be a file (WAL needs one), not ':memory:'")
        _check_studio_file(self.path)
        self.read_only = bool(read_only)
        self._local = threading.local()
        self._cons: list[sqlite3.Connection] = []
        self._cons_lock = threading.Lock()
        if self.read_only:
            if not self.path.is_file() or self.path.stat().st_size == 0:
                raise FileNotFoundError(f"no studio database at {self.path}")
            with self.connection() as con:
                self._check_schema_version(con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone())
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.connection() as con:
            con.executescript(SCHEMA)  # idempotent (IF NOT EXISTS); executescript commits itself
            with transaction(con):
                row = con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
                if row is None:
                    con.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
                else:
                    self._check_schema_version(row)

    def _check_schema_version(self, row: Any) -> None:
        """The ``meta`` row of the schema version must name this iocgym's."""
        if row is None or int(row[0]) != SCHEMA_VERSION:
            raise ValueError(f"{self.path}: studio schema version {None if row is None else row[0]}, "
                             f"this iocgym reads {SCHEMA_VERSION}")

    @contextmanager
    def connection(self) -> Iterator[sqlite3.Connection]:
        """This thread's connection (opened on first use, kept until :meth:`close`).

        Keeping connections open keeps the WAL file in place; a connection opened and closed
        per call would make SQLite checkpoint and delete the WAL on every close (several
        extra fsyncs per answer).
        """
        con = getattr(self._local, "con", None)
        if con is None:
            con = connect(self.path, read_only=self.read_only)
            self._local.con = con
            with self._cons_lock:
                self._cons.append(con)
        yield con

    def close(self) -> None:
        """Close every thread's connection (the database stays usable: they reopen on demand)."""
        with self._cons_lock:
            cons, self._cons = self._cons, []
            self._local = threading.local()
        for con in cons:
            try:
                con.close()
            except sqlite3.ProgrammingError:  # made in another thread that already closed it
                pass

    # -- studies and stimuli ------------------------------------------------------------------

    def create_study(self, name: str, config: dict[str, Any], stimuli: list[dict[str, Any]], activate: bool = True) -> int:
        """Store a study and its stimuli in one transaction; return its id.

        ``stimuli`` rows have keys ``item, slot, character, source, model, origin, payload``
        (``payload`` is JSON-serializable point data). With ``activate`` the new study becomes
        the one participants join.
        """
        with self.connection() as con, transaction(con):
            cur = con.execute(
                "INSERT INTO studies (name, config, created, active) VALUES (?, ?, ?, 0)",
                (name, json.dumps(config, sort_keys=True), time.time()),
            )
            study_id = int(cur.lastrowid)
            con.executemany(
                "INSERT INTO stimuli (study_id, item, slot, character, source, model, origin, payload) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (study_id, int(s["item"]), int(s["slot"]), s["character"], s["source"], s.get("model"), s["origin"], json.dumps(s["payload"], separators=(",", ":")))
                    for s in stimuli
                ],
            )
            if activate:
                con.execute("UPDATE studies SET active = (id = ?)", (study_id,))
        return study_id

    def active_study(self) -> dict[str, Any] | None:
        """The active study's ``{id, name, config, created}``, or ``None``."""
        with self.connection() as con:
            row = con.execute("SELECT * FROM studies WHERE active = 1 ORDER BY id DESC LIMIT 1").fetchone()
        return None if row is None else {"id": row["id"], "name": row["name"], "config": json.loads(row["config"]), "created": row["created"]}

    def study(self, study_id: int) -> dict[str, Any]:
        with self.connection() as con:
            row = con.execute("SELECT * FROM studies WHERE id = ?", (study_id,)).fetchone()
        if row is None:
            raise ValueError(f"no study {study_id} in {self.path}")
        return {"id": row["id"], "name": row["name"], "config": json.loads(row["config"]), "created": row["created"]}

    def studies(self) -> list[dict[str, Any]]:
        with self.connection() as con:
            rows = con.execute("SELECT id, name, created, active FROM studies ORDER BY id").fetchall()
        return [dict(r) for r in rows]

    def stimuli(self, study_id: int) -> list[dict[str, Any]]:
        """All stimuli of a study with their answer key (``source``), ordered by item and slot."""
        with self.connection() as con:
            rows = con.execute("SELECT * FROM stimuli WHERE study_id = ? ORDER BY item, slot", (study_id,)).fetchall()
        return [{**dict(r), "payload": json.loads(r["payload"])} for r in rows]

    # -- participants -------------------------------------------------------------------------

    def add_participant(self, token: str, study_id: int, plan: list[dict[str, Any]]) -> None:
        """Store a new participant with its randomized ``plan`` (one entry per page)."""
        with self.connection() as con, transaction(con):
            con.execute(
                "INSERT INTO participants (token, study_id, created, plan, position) VALUES (?, ?, ?, ?, 0)",
                (token, study_id, time.time(), json.dumps(plan, separators=(",", ":"))),
            )

    def participant(self, token: str) -> dict[str, Any] | None:
        with self.connection() as con:
            row = con.execute("SELECT * FROM participants WHERE token = ?", (token,)).fetchone()
        if row is None:
            return None
        out = dict(row)
        out["plan"] = json.loads(row["plan"])
        out["demographics"] = None if row["demographics"] is None else json.loads(row["demographics"])
        return out

    def participants(self, study_id: int) -> list[dict[str, Any]]:
        with self.connection() as con:
            rows = con.execute("SELECT * FROM participants WHERE study_id = ? ORDER BY created, token", (study_id,)).fetchall()
        return [
            {**dict(r), "plan": json.loads(r["plan"]), "demographics": None if r["demographics"] is None else json.loads(r["demographics"])}
            for r in rows
        ]

    def set_demographics(self, token: str, demographics: dict[str, Any]) -> str:
        """Store demographics once: ``"stored"``, ``"duplicate"`` (same data again) or ``"conflict"``."""
        payload = json.dumps(demographics, sort_keys=True)
        with self.connection() as con, transaction(con):
            row = con.execute("SELECT demographics FROM participants WHERE token = ?", (token,)).fetchone()
            if row is None:
                raise KeyError(token)
            if row["demographics"] is not None:
                return "duplicate" if row["demographics"] == payload else "conflict"
            con.execute("UPDATE participants SET demographics = ? WHERE token = ?", (payload, token))
        return "stored"

    def record_answer(self, token: str, position: int, choice: int, confidence: int) -> tuple[str, dict[str, Any]]:
        """Store the answer to page ``position`` atomically and advance the participant.

        Returns ``(status, info)`` with status one of:

        - ``"stored"``: the answer was written and the participant moved to the next page;
        - ``"duplicate"``: the same answer for this page was already stored (idempotent retry);
        - ``"conflict"``: this page was already answered differently (going back is refused);
        - ``"out_of_order"``: ``position`` is not the participant's current page (skipping);
        - ``"no_demographics"``: the demographics page has not been submitted yet;
        - ``"finished"``: every page is answered (only for a position past the last page).
        """
        with self.connection() as con, transaction(con):
            p = con.execute("SELECT * FROM participants WHERE token = ?", (token,)).fetchone()
            if p is None:
                raise KeyError(token)
            plan = json.loads(p["plan"])
            current = int(p["position"])
            if position < current:
                prev = con.execute("SELECT choice, confidence FROM responses WHERE token = ? AND position = ?", (token, position)).fetchone()
                same = prev is not None and int(prev["choice"]) == choice and int(prev["confidence"]) == confidence
                return ("duplicate" if same else "conflict"), {"position": current, "total": len(plan)}
            if current >= len(plan):
                return "finished", {"position": current, "total": len(plan)}
            if position > current:
                return "out_of_order", {"position": current, "total": len(plan)}
            if p["demographics"] is None:
                return "no_demographics", {"position": current, "total": len(plan)}
            page = plan[position]
            chosen_slot = int(page["slots"][choice])
            correct = int(chosen_slot == int(page["synthetic_slot"]))
            con.execute(
                "INSERT INTO responses (token, position, item, character, model, choice, chosen_slot, correct, confidence, answered) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (token, position, int(page["item"]), page["character"], page["model"], choice, chosen_slot, correct, confidence, time.time()),
            )
            new_position = current + 1
            finished = time.time() if new_position == len(plan) else None
            con.execute("UPDATE participants SET position = ?, finished = ? WHERE token = ?", (new_position, finished, token))
        return "stored", {"position": new_position, "total": len(plan)}

    def responses(self, study_id: int | None = None) -> list[dict[str, Any]]:
        """Every response (joined with its participant's study), ordered by token and position."""
        query = (
            "SELECT r.*, p.study_id FROM responses r JOIN participants p ON p.token = r.token"
            + (" WHERE p.study_id = ?" if study_id is not None else "")
            + " ORDER BY r.token, r.position"
        )
        with self.connection() as con:
            rows = con.execute(query, () if study_id is None else (study_id,)).fetchall()
        return [dict(r) for r in rows]

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` result (``"ok"`` when sound)."""
        with self.connection() as con:
            return str(con.execute("PRAGMA integrity_check").fetchone()[0])
