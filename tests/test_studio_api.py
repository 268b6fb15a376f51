"""The studio's HTTP API through Flask's test client: validation, enforcement, security."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest
from PIL import Image

from iocgym.datasets import load_uji
from iocgym.datasets.letters import render_image
from iocgym.studio import backends
from iocgym.studio.app import create_app
from iocgym.studio.db import StudioDB

ADMIN = "test-admin-token-0123456789"
CHARS = list("abcdk")
DEMO = {"age": 31, "gender": "female", "handedness": "right", "robotics_experience": "some"}


@pytest.fixture(scope="module")
def app(tmp_path_factory, uji_v1_dir):
    path = tmp_path_factory.mktemp("studio") / "studio.sqlite"
    app = create_app(path, admin_token=ADMIN, study_config={"characters": CHARS, "models": ["perturbation"], "seed": 3})
    yield app
    app.extensions["iocgym_studio"].close()


@pytest.fixture()
def client(app):
    return app.test_client()


def _join(client) -> str:
    r = client.post("/api/study/join")
    assert r.status_code == 201
    return r.get_json()["token"]


def _answer(client, tok, position, choice=0, confidence=3):
    return client.post(f"/api/study/{tok}/answer", json={"position": position, "choice": choice, "confidence": confidence})


def test_pages_and_security_headers(client):
    for path in ("/", "/draw", "/study", "/static/studio.css", "/static/draw.js", "/static/study.js"):
        r = client.get(path)
        assert r.status_code == 200, path
    r = client.get("/draw")
    assert "script-src 'self'" in r.headers["Content-Security-Policy"]
    assert r.headers["X-Content-Type-Options"] == "nosniff"


def test_the_study_intro_names_the_studys_number_of_options(tmp_path, uji_v1_dir):
    """The page had said five whatever the study's n_options."""
    app = create_app(tmp_path / "studio.sqlite", admin_token=ADMIN,
                     study_config={"characters": list("ab"), "models": ["perturbation"], "seed": 1})
    client = app.test_client()
    try:
        assert '<span id="n-options">five</span>' in client.get("/study").get_data(as_text=True)  # the design's
        r = client.post("/admin/api/study", json={"characters": list("ab"), "n_options": 3, "models": ["perturbation"]},
                        headers={"X-Admin-Token": ADMIN})
        assert r.status_code == 201, r.get_json()
        assert '<span id="n-options">three</span>' in client.get("/study").get_data(as_text=True)
    finally:
        app.extensions["iocgym_studio"].close()


def test_admin_needs_the_token(client):
    assert client.get("/admin").status_code == 403
    assert client.get("/admin?token=wrong-token-wrong-token").status_code == 403
    assert client.get(f"/admin?token={ADMIN}").status_code == 200
    for method, path in (("get", "/admin/api/study"), ("get", "/admin/api/results"), ("get", "/admin/api/export"),
                         ("post", "/admin/api/study"), ("post", "/admin/api/invitations"), ("get", "/admin/api/figure.png")):
        r = getattr(client, method)(path, json={})
        assert r.status_code == 403, path
        assert r.get_json()["error"]["status"] == 403
    r = client.get("/admin/api/study", headers={"X-Admin-Token": ADMIN})
    assert r.status_code == 200 and r.get_json()["study"]["config"]["characters"] == CHARS


def test_participant_never_receives_the_answer_key(client):
    tok = _join(client)
    r = client.post(f"/api/study/{tok}/demographics", json=DEMO)
    state = r.get_json()["state"]
    assert state["stage"] == "question" and len(state["options"]) == 5
    text = json.dumps(state)
    for word in ("synthetic", "human", "source", "slot", "model", "perturbation", "uji"):
        assert word not in text
    # every option is a normalized point sequence [x, y, t] in the unit box, times increasing
    for opt in state["options"]:
        pts = np.concatenate([np.array(s) for s in opt["strokes"]])
        assert pts.shape[1] == 3 and pts[:, :2].min() >= -1e-3 and pts[:, :2].max() <= 1 + 1e-3
        assert np.all(np.diff(pts[:, 2]) > 0)
        assert max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1])) == pytest.approx(1.0, abs=2e-3)


def test_order_randomized_per_participant(app, client):
    db: StudioDB = app.extensions["iocgym_studio"].db
    plans = [db.participant(_join(client))["plan"] for _ in range(6)]
    orders = {tuple(p["item"] for p in plan) for plan in plans}
    slot_orders = {tuple(p["slots"]) for plan in plans for p in plan}
    assert len(orders) > 1 and len(slot_orders) > 1
    for plan in plans:
        assert sorted(p["item"] for p in plan) == list(range(len(CHARS)))
        for p in plan:
            assert sorted(p["slots"]) == list(range(5)) and p["synthetic_slot"] == 4


def test_server_enforces_no_skipping_no_going_back(app, client):
    tok = _join(client)
    assert _answer(client, tok, 0).status_code == 409  # demographics first
    bad = dict(DEMO, age=12)
    assert client.post(f"/api/study/{tok}/demographics", json=bad).status_code == 400
    assert client.post(f"/api/study/{tok}/demographics", json=dict(DEMO, shoe="42")).status_code == 400
    assert client.post(f"/api/study/{tok}/demographics", json=DEMO).get_json()["status"] == "stored"
    assert client.post(f"/api/study/{tok}/demographics", json=DEMO).get_json()["status"] == "duplicate"
    assert client.post(f"/api/study/{tok}/demographics", json=dict(DEMO, age=40)).status_code == 409
    r = _answer(client, tok, 1)
    assert r.status_code == 409 and "skipping" in r.get_json()["error"]["message"]
    assert _answer(client, tok, 0, choice=2, confidence=4).get_json()["status"] == "stored"
    again = _answer(client, tok, 0, choice=2, confidence=4)
    assert again.status_code == 200 and again.get_json()["status"] == "duplicate"  # idempotent retry
    back = _answer(client, tok, 0, choice=3, confidence=4)
    assert back.status_code == 409 and "going back" in back.get_json()["error"]["message"]
    for bad_body in ({"position": 1, "choice": 5, "confidence": 3}, {"position": 1, "choice": 0, "confidence": 0},
                     {"position": 1, "choice": 0, "confidence": 6}, {"position": 1, "choice": True, "confidence": 3},
                     {"position": 1, "choice": 0}, {"position": 1, "choice": 0, "confidence": 3, "extra": 1}, [1, 2]):
        assert client.post(f"/api/study/{tok}/answer", json=bad_body).status_code == 400, bad_body
    for pos in range(1, len(CHARS)):
        assert _answer(client, tok, pos, choice=pos % 5).status_code == 200
    assert client.get(f"/api/study/{tok}").get_json()["stage"] == "done"
    assert _answer(client, tok, len(CHARS)).status_code == 409
    db: StudioDB = app.extensions["iocgym_studio"].db
    rows = [r for r in db.responses() if r["token"] == tok]
    plan = db.participant(tok)["plan"]
    assert [r["choice"] for r in rows] == [2] + [p % 5 for p in range(1, len(CHARS))]
    for r, page in zip(rows, plan):
        assert r["chosen_slot"] == page["slots"][r["choice"]]
        assert r["correct"] == int(page["slots"][r["choice"]] == page["synthetic_slot"])


def test_unknown_tokens_and_bad_bodies(client):
    for tok in ("short", "x" * 22, "../../etc/passwd", "a" * 100):
        r = client.get(f"/api/study/{tok}")
        assert r.status_code == 404
    tok = _join(client)
    r = client.post(f"/api/study/{tok}/demographics", data="not json", content_type="application/json")
    assert r.status_code == 400 and "JSON" in r.get_json()["error"]["message"]
    r = client.post("/api/draw", data=b"x" * (2 << 20), content_type="application/json")
    assert r.status_code == 413
    # nested too deeply for Python's parser (was a 500 with a RecursionError traceback)
    r = client.post("/api/draw", data=b"[" * 100_000 + b"]" * 100_000, content_type="application/json")
    assert r.status_code == 400 and "nested too deeply" in r.get_json()["error"]["message"]
    # valid JSON beyond Python's limit on integer digits: the parser's reason, not "must be JSON"
    r = client.post(f"/api/study/{tok}/demographics", data='{"age": %s}' % ("9" * 5000), content_type="application/json")
    assert r.status_code == 400 and "not valid JSON" in r.get_json()["error"]["message"]
    for falsy in ("0", "false", "[]"):  # were taken for "no backend given"
        r = client.post("/api/draw", data='{"strokes": [[[0, 0], [50, 50]]], "backend": %s}' % falsy,
                        content_type="application/json")
        assert r.status_code == 400 and "backend must be a string" in r.get_json()["error"]["message"], falsy
    r = client.post("/api/draw", json={"strokes": [[[0, 0], [50, 50]]], "backend": "kinematic", "erased": 0})
    assert r.status_code == 400 and "erased must be a list" in r.get_json()["error"]["message"]


def test_invitations_export_results(app, client):
    H = {"X-Admin-Token": ADMIN}
    r = client.post("/admin/api/invitations", json={"n": 3}, headers=H)
    toks = r.get_json()["tokens"]
    assert r.status_code == 201 and len(set(toks)) == 3
    assert client.post("/admin/api/invitations", json={"n": 0}, headers=H).status_code == 400
    for tok in toks:
        client.post(f"/api/study/{tok}/demographics", json=DEMO)
        for pos in range(len(CHARS)):
            assert _answer(client, tok, pos, choice=1, confidence=2).status_code == 200
    res = client.get("/admin/api/results", headers=H).get_json()["report"]
    assert res["n_participants"] >= 3 and res["n_pages"] == len(CHARS)
    csv_text = client.get("/admin/api/export?format=csv", headers=H).get_data(as_text=True)
    header = csv_text.splitlines()[0].split(",")
    assert {"token", "character", "choice", "correct", "confidence", "demographics_age",
            "synthetic_option", "shown_slots"} <= set(header)
    # the export alone tells which option held the robot's sample: correct == (choice == synthetic_option)
    rows = client.get("/admin/api/export", headers=H).get_json()["responses"]
    assert rows and all(bool(r["correct"]) == (r["choice"] == r["synthetic_option"]) for r in rows)
    assert all(len(r["shown_slots"]) == len(set(r["shown_slots"])) for r in rows)
    assert client.get("/admin/api/export?format=xml", headers=H).status_code == 400
    png = client.get("/admin/api/figure.png", headers=H)
    assert png.status_code == 200 and png.data[:4] == b"\x89PNG"
    assert client.post("/admin/api/study", json={"characters": ["not-a-char"]}, headers=H).status_code == 400
    assert client.post("/admin/api/study", json={"bogus": 1}, headers=H).status_code == 400


def test_demographics_reject_lists_and_objects(client):
    tok = _join(client)
    for key, value in (("gender", ["female"]), ("handedness", {"a": 1}), ("robotics_experience", 3)):
        r = client.post(f"/api/study/{tok}/demographics", json=dict(DEMO, **{key: value}))
        assert r.status_code == 400, (key, value)
        msg = r.get_json()["error"]["message"]
        assert msg.startswith(f"{key} must be one of") and "undisclosed" in msg
    assert client.get(f"/api/study/{tok}").get_json()["stage"] == "demographics"


def test_new_study_and_invitations_reject_wrong_types(app, client):
    H = {"X-Admin-Token": ADMIN}
    db: StudioDB = app.extensions["iocgym_studio"].db
    n_studies = len(db.studies())
    huge = "9" * 400
    bad = [
        ("models", '{"models": [["auto"]]}'),
        ("human_writers", '{"human_writers": 5}'),
        ("human_writers", '{"human_writers": null}'),
        ("human_writers", '{"human_writers": [["w01"]]}'),
        ("sample_rate_hz", '{"sample_rate_hz": %s}' % huge),
        ("warp", '{"warp": %s}' % huge),
        ("warp", '{"warp": 1.5}'),
        # a pause that overflowed the stimulus times to Infinity, which the study page could not parse
        ("pen_up_s", '{"characters": ["k", "t"], "models": ["perturbation"], "pen_up_s": 1e308}'),
        ("pen_up_s", '{"pen_up_s": 1e9}'),
        ("sample_rate_hz", '{"sample_rate_hz": true}'),
        ("n_options", '{"n_options": true}'),
        ("characters", '{"characters": [1, 2]}'),
        # the string "false" used to enable enrollment
        ("open_enrollment", '{"characters": ["a"], "models": ["perturbation"], "open_enrollment": "false"}'),
        ("open_enrollment", '{"characters": ["a"], "models": ["perturbation"], "open_enrollment": 0}'),
        ("seed", '{"characters": ["a"], "models": ["perturbation"], "seed": true}'),
        ("seed", '{"characters": ["a"], "models": ["perturbation"], "seed": -1}'),
    ]
    for field, raw in bad:
        r = client.post("/admin/api/study", data=raw, headers=H, content_type="application/json")
        assert r.status_code == 400, raw
        assert r.get_json()["error"]["message"].startswith(f"{field} must"), raw
    assert len(db.studies()) == n_studies
    r = client.post("/admin/api/invitations", json={"n": 1, "x": 2}, headers=H)
    assert r.status_code == 400 and "unknown fields ['x']" in r.get_json()["error"]["message"]


def test_replaced_study_answers_stay_readable(tmp_path, uji_v1_dir, capsys):
    H = {"X-Admin-Token": ADMIN}
    path = tmp_path / "studio.sqlite"
    app = create_app(path, admin_token=ADMIN, study_config={"characters": list("ab"), "models": ["perturbation"], "seed": 1})
    client = app.test_client()
    try:
        toks = [_join(client) for _ in range(2)]
        for tok in toks:
            assert client.post(f"/api/study/{tok}/demographics", json=DEMO).status_code == 200
        assert _answer(client, toks[0], 0, choice=1).status_code == 200
        # too few responses: results has report null, the figure 409 with the same explanation
        res = client.get("/admin/api/results", headers=H)
        assert res.status_code == 200 and res.get_json()["report"] is None
        fig = client.get("/admin/api/figure.png", headers=H)
        assert fig.status_code == 409 and fig.get_json()["error"]["message"].endswith(res.get_json()["message"])
        r = client.post("/admin/api/study", json={"characters": list("cd"), "models": ["perturbation"], "seed": 2}, headers=H)
        assert r.status_code == 201 and r.get_json()["study"]["id"] == 2
        # the replaced study's participants finish it; every answer is stored under study 1
        assert _answer(client, toks[0], 1, choice=2).get_json()["status"] == "stored"
        for pos in range(2):
            assert _answer(client, toks[1], pos, choice=pos).get_json()["status"] == "stored"
        # default: the active study (no answers yet)
        assert client.get("/admin/api/export", headers=H).get_json()["responses"] == []
        assert client.get("/admin/api/study", headers=H).get_json()["study"]["id"] == 2
        exp = client.get("/admin/api/export?study=1", headers=H).get_json()
        assert exp["study"]["id"] == 1 and len(exp["responses"]) == 4 and {x["token"] for x in exp["responses"]} == set(toks)
        csv_rows = client.get("/admin/api/export?study=1&format=csv", headers=H).get_data(as_text=True).splitlines()
        assert len(csv_rows) == 5
        st = client.get("/admin/api/study?study=1", headers=H).get_json()
        assert st["study"]["id"] == 1 and st["responses"] == 4 and st["completed"] == 2
        rep = client.get("/admin/api/results?study=1", headers=H).get_json()
        assert rep["study"] == 1 and rep["report"]["n_participants"] == 2
        png = client.get("/admin/api/figure.png?study=1", headers=H)
        assert png.status_code == 200 and png.data[:4] == b"\x89PNG"
        for q, status in (("3", 404), ("-1", 404), ("9" * 40, 404), ("x", 400), ("1.0", 400), ("", 400)):
            for ep in ("study", "results", "export", "figure.png"):
                r = client.get(f"/admin/api/{ep}?study={q}", headers=H)
                assert r.status_code == status, (ep, q)
                assert r.get_json()["error"]["status"] == status
    finally:
        app.extensions["iocgym_studio"].close()
        app.extensions["iocgym_studio"].db.close()
    from iocgym.cli import main

    assert main(["study", "analyze", str(path), "--study", "1", "--no-machine"]) == 0
    assert "2 participants x 2 pages" in capsys.readouterr().out  # `iocgym study analyze --study 1`


def test_draw_kinematic_returns_the_dataset_image_and_a_motion(client):
    char = [c for c in load_uji(1) if c.label == "b"][0]
    canvas = [(s * np.array([0.2, -0.2])).tolist() for s in char.strokes]  # tablet units -> "pixels", y down
    r = client.post("/api/draw", json={"strokes": canvas, "backend": "kinematic"})
    assert r.status_code == 200
    d = r.get_json()
    # the 28x28 image is the dataset pipeline's image of the same strokes (y up)
    expected = render_image([np.array(s) * np.array([1.0, -1.0]) for s in canvas])
    assert np.allclose(np.array(d["image"]), expected, atol=1e-3)
    assert "no robot" in d["kind"]
    gif = Image.open(io.BytesIO(base64.b64decode(d["animation_gif"].split(",", 1)[1])))
    assert gif.n_frames >= 10
    # the motion starts at the first stroke's start and ends at the last stroke's end (unit-size frame)
    ref = np.array(d["reference"])
    pts = np.concatenate([np.array(s) * np.array([1.0, -1.0]) for s in canvas])
    lo, hi = pts.min(0), pts.max(0)
    scale = 1.0 / (hi - lo).max()
    start = (np.array(canvas[0][0]) * [1, -1] - (lo + hi) / 2) * scale
    assert np.linalg.norm(ref[0] - start) < 0.05
    assert d["neighbours"][0]["label"] == "b" and d["neighbours"][0]["distance"] == pytest.approx(0.0, abs=1e-6)
    assert "AssocVAE" in d["neighbours_note"]


def test_draw_occlusion_and_validation(client):
    line = [[[0, 0], [100, 0]], [[0, 50], [100, 50]]]
    r = client.post("/api/draw", json={"strokes": line, "erased": [[50, 0, 5]], "backend": "kinematic"}).get_json()
    assert r["occluded_pixels"] > 0
    r2 = client.post("/api/draw", json={"strokes": line, "backend": "kinematic"}).get_json()
    assert r2["occluded_pixels"] == 0
    bad = [
        {"strokes": []},
        {"strokes": [[[0, 0], [1]]]},
        {"strokes": [[[0, 0], [1e9, 1]]]},
        {"strokes": [[[0, 0], [0, 0]]]},
        {"strokes": [[[0, 0], [1, 1]]] * 65},
        {"strokes": [[[i, i] for i in range(6000)]]},
        {"strokes": [[[0, 0], [1, 1]]], "erased": [[0, 0, -1]]},
        {"strokes": [[[0, 0], [1, 1]]], "backend": "nope"},
        {"strokes": [[[0, 0], [1, 1]]], "colour": "red"},
        # coordinates are JSON numbers: strings and booleans are not converted
        {"strokes": [[["0", "0"], ["10", "5"]]]},
        {"strokes": [[[False, False], [True, True]]]},
        {"strokes": [[[0, 0], [None, 1]]]},
        {"strokes": [[[0, 0], [10, 5]]], "erased": [["1", 1, 1]]},
        {"strokes": [[[0, 0], [10, 5]]], "erased": [[1, 1, True]]},
    ]
    for body in bad:
        resp = client.post("/api/draw", json=body)
        assert resp.status_code == 400, body
        assert "message" in resp.get_json()["error"]
    assert "JSON numbers" in client.post("/api/draw", json=bad[-4]).get_json()["error"]["message"]
    nan = client.post("/api/draw", data='{"strokes": [[[0, 0], [NaN, 1]]]}', content_type="application/json")
    assert nan.status_code == 400
    # a 400-digit integer overflows float64: 400, not 500
    huge = "9" * 400
    for raw in ('{"strokes": [[[0, 0], [%s, 1]]]}' % huge, '{"strokes": [[[0, 0], [10, 1]]], "erased": [[0, 0, %s]]}' % huge):
        resp = client.post("/api/draw", data=raw, content_type="application/json")
        assert resp.status_code == 400 and "out-of-range" in resp.get_json()["error"]["message"], raw
    # a drawing of (denormal) size 5e-324 has an infinite scale to the image: rejected as a dot
    for tiny in (5e-324, 1e-300, 1e-12):
        resp = client.post("/api/draw", json={"strokes": [[[0, 0], [tiny, tiny]]], "backend": "kinematic"})
        assert resp.status_code == 400, tiny
        assert "no extent" in resp.get_json()["error"]["message"]
        assert "NaN" not in resp.get_json()["error"]["message"]
    assert client.post("/api/draw", json={"strokes": [[[0, 0], [1e-3, 0]]], "backend": "kinematic"}).status_code == 200


def test_reference_path_time_law():
    # a straight stroke of length 1 at mean speed 1: minimum-jerk, rest to rest, duration 1 s
    ref, down = backends.reference_path([np.array([[0.0, 0.0], [1.0, 0.0]])], size=1.0, dt=0.01, speed=1.0, smooth_sigma=0)
    assert down.all() and len(ref) == 101
    tau = np.linspace(0, 1, 101)
    assert np.allclose(ref[:, 0] + 0.5, 10 * tau**3 - 15 * tau**4 + 6 * tau**5, atol=1e-9)
    # two strokes: a pen-up move joins them
    ref, down = backends.reference_path([np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 1.0], [1.0, 1.0]])])
    assert down[0] and down[-1] and not down.all()


@pytest.mark.skipif(not backends.kuka_available()[0], reason="iocgym/KukaLetterWriting-v0 is not installed")
def test_draw_with_the_kuka_arm(client):
    theta = np.linspace(0, 2 * np.pi, 60)
    circle = np.column_stack([100 + 60 * np.cos(theta), 100 + 60 * np.sin(theta)]).tolist()
    r = client.post("/api/draw", json={"strokes": [circle], "backend": "kuka"})
    assert r.status_code == 200
    d = r.get_json()
    assert "KUKA" in d["kind"] and d["units"] == "m"
    trace = np.array(d["trace"])
    ref = np.array(d["reference"])
    assert len(trace) > 10
    # the pen tip follows the reference on the board: within 2 cm over the executed part
    n = min(len(trace), len(ref))
    assert np.median(np.linalg.norm(trace[:n] - ref[:n], axis=1)) < 0.02


def test_cli_serve_rejects_bad_options(tmp_path, capsys):
    from iocgym.cli import main

    assert main(["serve", "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
    assert main(["serve", "--threads", "0"]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["serve", "--port", "0", "--db", str(tmp_path / "x.sqlite"), "--study-config", str(bad)]) == 2
    assert "not JSON" in capsys.readouterr().err
    unknown = tmp_path / "unknown.json"
    unknown.write_text('{"colour": "red"}')
    assert main(["serve", "--port", "0", "--db", str(tmp_path / "x.sqlite"), "--study-config", str(unknown)]) == 2
    assert "unknown study configuration keys" in capsys.readouterr().err


@pytest.mark.skipif(not backends.kuka_available()[0], reason="iocgym/KukaLetterWriting-v0 is not installed")
def test_the_kuka_arm_writes_corners_and_straight_strokes_to_the_end():
    """At the env's 300 N/m along the normal these ended early (the pen jumped off the board)."""
    backend = backends.KukaBackend(n_frames=1, frame_size=64)
    try:
        for strokes in ([[[20, 20], [120, 20], [20, 120], [120, 120]]], [[[10, 10], [60, 80], [110, 10]]],
                        [[[0, 50], [100, 50]]], [[[10, 100], [10, 10], [90, 100], [90, 10]]]):
            result = backend.run(backends.prepare_request({"strokes": strokes}))
            assert result.metrics["completed"] == 1.0 and not result.notes, (strokes, result.notes)
            assert result.metrics["tracking_rmse"] < 0.012  # m, on a 10 cm symbol
    finally:
        backend.close()


@pytest.mark.skipif(not backends.kuka_available()[0], reason="iocgym/KukaLetterWriting-v0 is not installed")
def test_kuka_frames_are_the_same_from_any_request_thread(frames_from_two_threads):
    # frames came back black when a second request thread rendered
    theta = np.linspace(0, 2 * np.pi, 40)
    req = backends.prepare_request({"strokes": [np.column_stack([100 + 60 * np.cos(theta), 100 + 60 * np.sin(theta)]).tolist()]})
    backend = backends.KukaBackend(n_frames=4)
    frames = frames_from_two_threads(backend, req)
    backend.close()
    arm = [f[:, : f.shape[1] // 2].astype(float) for f in frames]
    assert arm[0].std() > 10 and np.array_equal(arm[0], arm[1])


def test_an_oversized_body_through_the_real_server_gets_the_json_error(tmp_path, uji_v1_dir):
    """waitress's own limit lies above the app's, so a body just over ``MAX_BODY`` gets the API's
    JSON 413 (with or without a Content-Length) rather than waitress's plain-text page."""
    import http.client
    import urllib.parse

    from iocgym.studio.app import MAX_BODY, ServerThread

    payload = b"[" + b"0," * (MAX_BODY // 2) + b"0]"
    app = create_app(tmp_path / "studio.sqlite", admin_token=ADMIN,
                     study_config={"characters": CHARS, "models": ["perturbation"], "seed": 3})
    with ServerThread(app, threads=2) as server:  # closes the app when done
        url = urllib.parse.urlsplit(server.url)
        for chunked in (False, True):
            conn = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
            body = iter([payload[i:i + 65536] for i in range(0, len(payload), 65536)]) if chunked else payload
            conn.request("POST", "/api/draw", body=body, headers={"Content-Type": "application/json"},
                         encode_chunked=chunked)
            r = conn.getresponse()
            assert r.status == 413 and r.getheader("Content-Type", "").startswith("application/json")
            assert json.loads(r.read())["error"]["status"] == 413
            conn.close()
