"""Studio API paths that run without UJI data (coverage audit): a server missing UJI v1 answers
503 saying how to get it (it had been a bare 500), the Draw page still draws; an invitation-only
study refuses open joins; the answer key of a hand-made study checks the export; the database
refuses a schema it cannot read."""

from __future__ import annotations

import sqlite3

import pytest

from iocgym.studio.app import create_app
from iocgym.studio.db import StudioDB
from iocgym.studio.study import StudyConfig

ADMIN = "coverage-admin-token-0123456789"
DEMO = {"age": 40, "gender": "undisclosed", "handedness": "left", "robotics_experience": "none"}


@pytest.fixture()
def no_data(tmp_path, monkeypatch):
    """A data home without UJI: generated caches go there too, so nothing is found."""
    home = tmp_path / "data"
    home.mkdir()
    monkeypatch.setenv("IOCGYM_DATA", str(home))
    return home


def _error(r, status):
    assert r.status_code == status, r.get_data(as_text=True)
    err = r.get_json()["error"]
    assert err["status"] == status
    return err["message"]


def test_a_server_without_uji_answers_503_with_the_fix_and_still_draws(tmp_path, no_data):
    app = create_app(tmp_path / "studio.sqlite", admin_token=ADMIN)
    client = app.test_client()
    try:
        for r in (client.post("/api/study/join"), client.get("/admin/api/study", headers={"X-Admin-Token": ADMIN})):
            msg = _error(r, 503)
            assert "UJI v1 files missing" in msg and "iocgym data download uji --version 1" in msg
        r = client.post("/api/draw", json={"strokes": [[[0, 0], [10, 20], [20, 0]]], "backend": "kinematic"})
        assert r.status_code == 200, r.get_data(as_text=True)
        d = r.get_json()
        assert d["neighbours"] == []
        assert "iocgym data download uji --version 1" in d["neighbours_note"]
        assert len(d["image"]) == 28 and d["animation_gif"].startswith("data:image/gif;base64,")
    finally:
        app.extensions["iocgym_studio"].close()


def _hand_made_study(path, open_enrollment):
    """Two characters, three options: slots 0 and 1 human, slot 2 the robot's (the answer key)."""
    cfg = StudyConfig(characters=["a", "b"], n_options=3, models=["perturbation"], human_writers=["w09"],
                      open_enrollment=open_enrollment).to_dict()
    cfg["resolved_models"] = ["perturbation"]
    payload = {"strokes": [[[0.0, 0.0, 0.0], [1.0, 1.0, 0.02]]], "duration": 0.02}
    stimuli = [{"item": item, "slot": slot, "character": ch, "source": "synthetic" if slot == 2 else "human",
                "model": "perturbation" if slot == 2 else None, "origin": f"hand/{ch}/{slot}", "payload": payload}
               for item, ch in enumerate("ab") for slot in range(3)]
    db = StudioDB(path)
    study_id = db.create_study("hand-made", cfg, stimuli)
    db.close()
    return study_id


def test_an_invitation_only_study_and_its_answer_key(tmp_path, no_data):
    path = tmp_path / "studio.sqlite"
    study_id = _hand_made_study(path, open_enrollment=False)
    app = create_app(path, admin_token=ADMIN)
    client = app.test_client()
    admin = {"X-Admin-Token": ADMIN}
    try:
        assert "invited participants only" in _error(client.post("/api/study/join"), 403)
        for body, what in (({"n": 0}, "n must be an integer in 1..1000"), ({"n": True}, "n must be an integer"),
                           ({"n": 1, "m": 2}, "unknown fields ['m']; allowed: n")):
            assert what in _error(client.post("/admin/api/invitations", json=body, headers=admin), 400)
        r = client.post("/admin/api/invitations", json={"n": 2}, headers=admin)
        assert r.status_code == 201
        tok, other = r.get_json()["tokens"]
        state = client.get(f"/api/study/{tok}").get_json()
        assert state["stage"] == "demographics" and state["total"] == 2 and state["n_options"] == 3
        assert client.post(f"/api/study/{tok}/demographics", json=DEMO).status_code == 200
        plan = app.extensions["iocgym_studio"].db.participant(tok)["plan"]
        # page 0: pick the robot's option (correct); page 1: a human one (wrong)
        robot0 = plan[0]["slots"].index(2)
        human1 = next(i for i, s in enumerate(plan[1]["slots"]) if s != 2)
        for pos, choice in ((0, robot0), (1, human1)):
            state = client.get(f"/api/study/{tok}").get_json()
            assert state["stage"] == "question" and len(state["options"]) == 3
            assert state["character"] == plan[pos]["character"] and "source" not in str(state["options"])
            r = client.post(f"/api/study/{tok}/answer", json={"position": pos, "choice": choice, "confidence": 4})
            assert r.status_code == 200 and r.get_json()["status"] == "stored"
        assert client.get(f"/api/study/{tok}").get_json()["stage"] == "done"
        rows = client.get("/admin/api/export", headers=admin).get_json()["responses"]
        assert [(r["position"], r["correct"], r["synthetic_option"]) for r in rows] == [
            (0, 1, robot0), (1, 0, plan[1]["slots"].index(2))]
        assert [r["chosen_slot"] for r in rows] == [2, plan[1]["slots"][human1]]
        assert rows[0]["demographics_age"] == 40 and rows[0]["shown_slots"] == plan[0]["slots"]
        # too few responses for the statistics: a message, and 409 for the figure (not a 500)
        res = client.get("/admin/api/results", headers=admin).get_json()
        assert res["study"] == study_id and res["report"] is None and res["message"]
        assert "no figure yet" in _error(client.get("/admin/api/figure.png", headers=admin), 409)
        assert "study must be a study id" in _error(client.get("/admin/api/export?study=x1", headers=admin), 400)
        assert f"the studies are [{study_id}]" in _error(client.get("/admin/api/export?study=7", headers=admin), 404)
        assert "format must be json or csv" in _error(client.get("/admin/api/export?format=xml", headers=admin), 400)
    finally:
        app.extensions["iocgym_studio"].close()


def test_the_database_refuses_a_schema_it_cannot_read(tmp_path):
    path = tmp_path / "studio.sqlite"
    StudioDB(path).close()
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    for read_only in (False, True):
        with pytest.raises(ValueError, match="studio schema version 99, this iocgym reads 1"):
            StudioDB(path, read_only=read_only)
    with pytest.raises(FileNotFoundError, match="no studio database at"):
        StudioDB(tmp_path / "missing.sqlite", read_only=True)
    with pytest.raises(ValueError, match="must be a file"):
        StudioDB(":memory:")
    with pytest.raises(ValueError, match="admin token must have at least 16 characters"):
        create_app(tmp_path / "other.sqlite", admin_token="short")
