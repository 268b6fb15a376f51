"""Load and crash tests of the studio on loopback (127.0.0.1 only; bounded in count and time).

- 50 simulated participants answer concurrently (with idempotent retries and refused attempts
  to go back); afterwards the database holds exactly their answers, nothing else.
- A server killed with SIGKILL mid-run loses no answer it acknowledged.
- The draw endpoint's median and 95th-percentile latency are printed.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from iocgym.studio import backends
from iocgym.studio.app import ServerThread, create_app
from iocgym.studio.db import StudioDB

ADMIN = "load-admin-token-0123456789"
N_PARTICIPANTS = 50
CHARS = list("abcdeghkmnpqrsuwyz23")  # the thesis's 20 pages
DEADLINE_S = 150.0
DEMO = {"age": 25, "gender": "undisclosed", "handedness": "right", "robotics_experience": "none"}


def _request(base: str, method: str, path: str, body=None, timeout: float = 30.0):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def test_fifty_concurrent_participants_lose_and_corrupt_nothing(tmp_path, uji_v1_dir):
    app = create_app(tmp_path / "load.sqlite", admin_token=ADMIN, study_config={"characters": CHARS, "models": ["perturbation"]})
    app.extensions["iocgym_studio"].ensure_study()
    log: dict[str, list[tuple[int, int, int]]] = {}
    errors: list[str] = []
    lock = threading.Lock()
    start = threading.Barrier(N_PARTICIPANTS)
    t_end = time.monotonic() + DEADLINE_S

    def participant(i: int, base: str) -> None:
        rng = np.random.default_rng(i)
        try:
            start.wait(timeout=30)
            status, j = _request(base, "POST", "/api/study/join")
            assert status == 201, j
            tok = j["token"]
            assert _request(base, "POST", f"/api/study/{tok}/demographics", DEMO)[0] == 200
            mine = []
            for pos in range(len(CHARS)):
                if time.monotonic() > t_end:
                    raise TimeoutError("deadline passed")
                status, state = _request(base, "GET", f"/api/study/{tok}")
                assert status == 200 and state["position"] == pos, state
                choice, conf = int(rng.integers(5)), int(rng.integers(1, 6))
                status, r = _request(base, "POST", f"/api/study/{tok}/answer", {"position": pos, "choice": choice, "confidence": conf})
                assert status == 200 and r["status"] == "stored", r
                mine.append((pos, choice, conf))
                if pos % 7 == 3:  # a retry of the same answer (a lost reply) is idempotent
                    status, r = _request(base, "POST", f"/api/study/{tok}/answer", {"position": pos, "choice": choice, "confidence": conf})
                    assert status == 200 and r["status"] == "duplicate", r
                if pos % 7 == 5:  # going back to change an answer is refused
                    status, _ = _request(base, "POST", f"/api/study/{tok}/answer", {"position": pos, "choice": (choice + 1) % 5, "confidence": conf})
                    assert status == 409
            with lock:
                log[tok] = mine
        except Exception as exc:  # noqa: BLE001 - reported below
            with lock:
                errors.append(f"participant {i}: {exc!r}")

    with ServerThread(app, threads=8) as server:
        threads = [threading.Thread(target=participant, args=(i, server.url)) for i in range(N_PARTICIPANTS)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=DEADLINE_S + 30)
        elapsed = time.perf_counter() - t0
    assert not errors, errors[:5]
    assert len(log) == N_PARTICIPANTS
    db = StudioDB(tmp_path / "load.sqlite")
    assert db.integrity_check() == "ok"
    rows = db.responses()
    assert len(rows) == N_PARTICIPANTS * len(CHARS)
    study = db.active_study()
    parts = {p["token"]: p for p in db.participants(study["id"])}
    assert set(parts) == set(log)
    for tok, answers in log.items():
        got = [(r["position"], r["choice"], r["confidence"]) for r in rows if r["token"] == tok]
        assert got == answers
        p = parts[tok]
        assert p["position"] == len(CHARS) and p["finished"] is not None
        for r, page in zip((r for r in rows if r["token"] == tok), p["plan"]):
            assert r["item"] == page["item"] and r["character"] == page["character"]
            assert r["chosen_slot"] == page["slots"][r["choice"]]
            assert r["correct"] == int(page["slots"][r["choice"]] == page["synthetic_slot"])
    print(f"\n{N_PARTICIPANTS} participants x {len(CHARS)} pages answered concurrently in {elapsed:.1f} s on {os.cpu_count()} cores")


def test_sigkill_loses_no_acknowledged_answer(tmp_path, uji_v1_dir):
    cfg = tmp_path / "study.json"
    cfg.write_text(json.dumps({"characters": CHARS, "models": ["perturbation"]}))
    db_path = tmp_path / "crash.sqlite"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "iocgym.cli", "serve", "--port", "0", "--db", str(db_path), "--admin-token", ADMIN,
         "--study-config", str(cfg), "--threads", "4"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )
    try:
        base = None
        t_start = time.monotonic()
        while base is None and time.monotonic() - t_start < 60:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("iocgym studio on "):
                base = line.split()[3]
        assert base, "the server did not start"
        banner = [proc.stdout.readline() for _ in range(6)]  # draw, study, admin and one line per backend
        assert any(line.startswith("  draw backend assoc-vae: ") for line in banner), banner
        acked: list[tuple[str, int, int, int]] = []
        stop = threading.Event()
        lock = threading.Lock()

        def worker(i: int) -> None:
            rng = np.random.default_rng(100 + i)
            while not stop.is_set():
                try:
                    _, j = _request(base, "POST", "/api/study/join", timeout=5)
                    tok = j["token"]
                    _request(base, "POST", f"/api/study/{tok}/demographics", DEMO, timeout=5)
                    for pos in range(len(CHARS)):
                        choice, conf = int(rng.integers(5)), int(rng.integers(1, 6))
                        status, r = _request(base, "POST", f"/api/study/{tok}/answer", {"position": pos, "choice": choice, "confidence": conf}, timeout=5)
                        if status == 200:
                            with lock:
                                acked.append((tok, pos, choice, conf))
                except (OSError, urllib.error.URLError, KeyError, json.JSONDecodeError):
                    return  # the server is gone

        workers = [threading.Thread(target=worker, args=(i,)) for i in range(6)]
        for w in workers:
            w.start()
        t_kill = time.monotonic() + 30
        while time.monotonic() < t_kill:
            time.sleep(0.2)
            with lock:
                if len(acked) >= 150:
                    break
        os.kill(proc.pid, signal.SIGKILL)  # mid-flight: requests are still being sent
        proc.wait(timeout=10)
        stop.set()
        for w in workers:
            w.join(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert len(acked) >= 50
    db = StudioDB(db_path)
    assert db.integrity_check() == "ok"
    stored = {(r["token"], r["position"]): (r["choice"], r["confidence"]) for r in db.responses()}
    for tok, pos, choice, conf in acked:
        assert stored.get((tok, pos)) == (choice, conf)


def test_draw_latency(tmp_path, uji_v1_dir, tiny_assoc_vae, capsys):
    app = create_app(tmp_path / "draw.sqlite", admin_token=ADMIN, study_config={"characters": list("ab"), "models": ["perturbation"]},
                     assoc_vae=tiny_assoc_vae)
    theta = np.linspace(0, 2 * np.pi, 80)
    strokes = [np.column_stack([150 + 80 * np.cos(theta), 150 + 100 * np.sin(theta)]).tolist(), [[150, 40], [150, 260]]]
    names = ["kinematic"] + (["kuka"] if backends.kuka_available()[0] else []) + ["assoc-vae"]
    report = []
    with ServerThread(app, threads=4) as server:
        for name in names:
            n_req, n_clients = (12, 3) if name == "kinematic" else (4, 2)
            assert _request(server.url, "POST", "/api/draw", {"strokes": strokes, "backend": name}, timeout=120)[0] == 200  # warm-up
            lat: list[float] = []
            lock = threading.Lock()

            def client(k: int) -> None:
                for _ in range(n_req // n_clients):
                    t0 = time.perf_counter()
                    status, _ = _request(server.url, "POST", "/api/draw", {"strokes": strokes, "backend": name}, timeout=120)
                    with lock:
                        lat.append(time.perf_counter() - t0)
                    assert status == 200

            ts = [threading.Thread(target=client, args=(k,)) for k in range(n_clients)]
            for t in ts:
                t.start()
            for t in ts:
                t.join(timeout=300)
            assert len(lat) == n_req
            p50 = statistics.median(lat)
            p95 = float(np.percentile(lat, 95))
            report.append(f"/api/draw backend={name}: {n_req} requests from {n_clients} concurrent clients, "
                          f"median {1000 * p50:.0f} ms, p95 {1000 * p95:.0f} ms ({os.cpu_count()} cores)")
    with capsys.disabled():
        print("\n" + "\n".join(report))


def test_loopback_server_rejects_foreign_host_headers(tmp_path, uji_v1_dir):
    app = create_app(tmp_path / "host.sqlite", admin_token=ADMIN, study_config={"characters": list("ab"), "models": ["perturbation"]})
    with ServerThread(app, threads=2) as server:
        assert _request(server.url, "GET", "/api/health")[0] == 200
        req = urllib.request.Request(server.url + "/api/health", headers={"Host": "evil.example:80"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=10)
        assert err.value.code == 400


def _ipv6_loopback() -> bool:
    import socket

    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


def test_host_names_of_host_headers():
    from iocgym.studio.app import host_name

    assert host_name("[::1]:8000") == "[::1]" and host_name("[::1]") == "[::1]"
    assert host_name("LocalHost:80") == "localhost" and host_name("127.0.0.1") == "127.0.0.1"
    assert host_name("evil.example:80") == "evil.example"


@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback on this machine")
def test_ipv6_loopback_server_serves_its_own_host_only(tmp_path, uji_v1_dir):
    app = create_app(tmp_path / "host6.sqlite", admin_token=ADMIN, study_config={"characters": list("ab"), "models": ["perturbation"]})
    with ServerThread(app, host="::1", threads=2) as server:
        assert server.url.startswith("http://[::1]:")
        assert _request(server.url, "GET", "/api/health")[0] == 200
        req = urllib.request.Request(server.url + "/api/health", headers={"Host": "evil.example:80"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=10)
        assert err.value.code == 400
