"""The studio's chapter 5 Draw backend (``assoc-vae``): drawn image -> AssocVAE -> Baxter motion -> MuJoCo.

Truth comes from calling the parts directly: the model's own prediction and occluded inference,
the environment's execution and the forward kinematics of the motion. The model is a small
AssocVAE fitted on real pairs of the 5.6.1 generator (UJI v1 originals of five letters; the
``tiny_assoc_vae`` fixture of conftest.py).
"""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from PIL import Image
from threadpoolctl import threadpool_limits

import torch  # noqa: F401  (before any MuJoCo GL context)

from iocgym.agents.assoc_vae import AssocVAE
from iocgym.datasets import image_motion as im
from iocgym.datasets import load_uji
from iocgym.studio import backends, baxter_backend
from iocgym.studio.app import create_app

ADMIN = "test-admin-token-0123456789"
LETTERS = "aceol"


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def letters(uji_v1_dir):
    return im.single_stroke_characters(load_uji(1, root=uji_v1_dir), LETTERS)


@pytest.fixture(scope="module")
def checkpoint(tiny_assoc_vae):
    return tiny_assoc_vae


@pytest.fixture(scope="module")
def app(tmp_path_factory, checkpoint):
    app = create_app(tmp_path_factory.mktemp("studio") / "studio.sqlite", admin_token=ADMIN,
                     study_config={"characters": list("ab"), "models": ["perturbation"], "seed": 3}, assoc_vae=checkpoint)
    yield app
    app.extensions["iocgym_studio"].close()


def _canvas(char) -> list:
    return [(s * np.array([0.2, -0.2])).tolist() for s in char.strokes]  # tablet units -> "pixels", y down


def test_draw_runs_the_models_motion_on_the_baxter(app, checkpoint, letters):
    client = app.test_client()
    listed = {b["name"]: b for b in client.get("/api/backends").get_json()["backends"]}
    assert listed["assoc-vae"]["available"], listed["assoc-vae"]
    char = next(c for c in letters if c.label == "e")
    r = client.post("/api/draw", json={"strokes": _canvas(char), "backend": "assoc-vae"})
    assert r.status_code == 200, r.get_json()
    d = r.get_json()
    assert "Baxter" in d["kind"] and "eq. 5.13" in d["kind"] and d["units"] == "m"
    # independent truth: the model's own eq. 5.13 prediction, executed by the env, and its FK path
    image = backends.prepare_request({"strokes": _canvas(char)}).image
    assert np.allclose(np.array(d["image"]), image, atol=1e-3)
    vae = AssocVAE.load(checkpoint)
    motion = vae.predict(image[None])[0]
    from iocgym.envs.image_to_motion_writing import ImageToMotionWritingEnv

    env = ImageToMotionWritingEnv()
    out = env.execute(motion)
    np.testing.assert_allclose(np.array(d["trace"]), out["path"], atol=1e-5)
    np.testing.assert_allclose(np.array(d["reference"]), im.motions_to_paths(motion[None])[0], atol=1e-5)
    down = out["height"] < env.ink_threshold
    assert d["trace_pen_down"] == down.tolist()
    assert d["metrics"]["ink_fraction"] == pytest.approx(down.mean(), abs=1e-5)
    assert down.mean() > 0.5  # a model fitted on real motions keeps the pen on the surface
    drawn = im.paths_to_images([env.drawn_strokes(out["path"], out["height"])])[0]
    assert d["metrics"]["pixel_error"] == pytest.approx(float(np.sum((drawn - image) ** 2)), rel=1e-4)
    # the page shows the model's reconstruction, and the neighbours are the model's latent ones
    assert [x["caption"] for x in d["images"]] == ["the model's reconstruction of the input"]
    assert "latent" in d["neighbours_note"]
    z = vae.encode_images(image[None])[0][0]
    uji = backends.ImageNeighbours().load()
    dist = np.linalg.norm(vae.encode_images(uji.images_.reshape(-1, 28, 28))[0] - z, axis=1)
    assert d["neighbours"][0]["label"] == str(uji.labels_[np.argmin(dist)])
    assert d["neighbours"][0]["distance"] == pytest.approx(float(dist.min()), abs=2e-3)
    gif = Image.open(io.BytesIO(base64.b64decode(d["animation_gif"].split(",", 1)[1])))
    assert gif.n_frames >= 10 and gif.size == (480, 240)  # the arm beside the ink panel
    env.close()


def test_erased_pixels_go_through_the_latent_cem(app, checkpoint, letters):
    client = app.test_client()
    char = next(c for c in letters if c.label == "o")
    canvas = _canvas(char)
    pts = np.concatenate([np.array(s) for s in canvas])
    centre = ((pts.min(0) + pts.max(0)) / 2).tolist()
    erased = [[centre[0], centre[1] - 0.25 * float(np.ptp(pts[:, 1])), 0.2 * float(np.ptp(pts, axis=0).max())]]
    d = client.post("/api/draw", json={"strokes": canvas, "erased": erased, "backend": "assoc-vae"}).get_json()
    req = backends.prepare_request({"strokes": canvas, "erased": erased})
    assert d["occluded_pixels"] == int(req.occlusion.sum()) > 0
    res = AssocVAE.load(checkpoint).infer_occluded(req.image, ~req.occlusion, n_iter=20, n_samples=20, random_state=req.seed)
    np.testing.assert_allclose(np.array(d["reference"]), im.motions_to_paths(res.motion[None])[0], atol=1e-5)
    captions = [x["caption"] for x in d["images"]]
    assert captions == ["recovered by the latent CEM", "input completed: seen pixels kept, erased ones filled"]
    completed = np.asarray(Image.open(io.BytesIO(base64.b64decode(d["images"][1]["png"].split(",", 1)[1]))))[::6, ::6] / 255.0
    assert np.abs(completed - res.completed).max() < 1 / 255 + 1e-6
    assert "eq. 5.14" in d["kind"] and "unobserved" in d["kind"]


def test_unavailable_without_a_checkpoint_and_clear_errors(tmp_path, checkpoint, monkeypatch, capsys):
    monkeypatch.setenv(baxter_backend.CHECKPOINT_ENV, str(tmp_path / "missing.pt"))
    ok, reason = baxter_backend.assoc_vae_available()
    assert not ok and "iocgym serve --assoc-vae" in reason and "missing.pt" in reason
    app = create_app(tmp_path / "s.sqlite", admin_token=ADMIN, study_config={"characters": list("ab"), "models": ["perturbation"], "seed": 3})
    client = app.test_client()
    listed = {b["name"]: b for b in client.get("/api/backends").get_json()["backends"]}
    assert not listed["assoc-vae"]["available"] and "missing.pt" in listed["assoc-vae"]["reason"]
    line = [[[0, 0], [100, 0]]]
    r = client.post("/api/draw", json={"strokes": line, "backend": "assoc-vae"})
    assert r.status_code == 503 and "not available" in r.get_json()["error"]["message"]
    # a corrupt checkpoint: 503 with the reason, and the studio keeps serving the other backends
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    app2 = create_app(tmp_path / "s2.sqlite", admin_token=ADMIN, study_config={"characters": list("ab"), "models": ["perturbation"], "seed": 3},
                      assoc_vae=bad)
    c2 = app2.test_client()
    r = c2.post("/api/draw", json={"strokes": line, "backend": "assoc-vae"})
    assert r.status_code == 503 and "cannot read AssocVAE checkpoint" in r.get_json()["error"]["message"]
    assert c2.post("/api/draw", json={"strokes": line, "backend": "kinematic"}).status_code == 200
    with pytest.raises(ValueError, match="no AssocVAE checkpoint"):
        create_app(tmp_path / "s3.sqlite", admin_token=ADMIN, assoc_vae=tmp_path / "nope.pt")
    # everything erased: nothing left to read
    backend = baxter_backend.AssocVAEBackend(checkpoint)
    req = backends.prepare_request({"strokes": line})
    req.occlusion[:] = True
    with pytest.raises(ValueError, match="every pixel"):
        backend.run(req)
    from iocgym.cli import main

    assert main(["serve", "--port", "0", "--db", str(tmp_path / "x.sqlite"), "--assoc-vae", str(tmp_path / "nope.pt")]) == 2
    assert "--assoc-vae" in capsys.readouterr().err
    for a in (app, app2):
        a.extensions["iocgym_studio"].close()


def test_render_pose_shows_the_ink_and_checks_its_input():
    from iocgym.envs.image_to_motion_writing import MOTION_CENTER, ImageToMotionWritingEnv

    env = ImageToMotionWritingEnv(render_mode="rgb_array", width=96, height=96)
    out = env.execute(MOTION_CENTER)
    plain = env.render_pose(out["joints"][0])
    line = np.column_stack([np.linspace(-0.03, 0.03, 20), np.zeros(20)])
    inked = env.render_pose(out["joints"][0], [line])
    assert plain.shape == (96, 96, 3) and np.abs(inked.astype(int) - plain.astype(int)).sum() > 0
    matte = env.render_pose(out["joints"][0], preview=True)
    assert np.abs(matte.astype(int) - plain.astype(int)).sum() > 0
    assert np.array_equal(env.render_pose(out["joints"][0]), plain)  # the flag does not stick
    with pytest.raises(ValueError, match="7 finite angles"):
        env.render_pose(np.zeros(6))
    with pytest.raises(ValueError, match="rgb_array"):
        ImageToMotionWritingEnv().render_pose(out["joints"][0])
    env.close()


def test_frames_are_the_same_from_any_request_thread(checkpoint, frames_from_two_threads):
    backend = baxter_backend.AssocVAEBackend(checkpoint, n_frames=3, frame_size=96)
    theta = np.linspace(0, 2 * np.pi, 40)
    req = backends.prepare_request({"strokes": [np.column_stack([100 + 60 * np.cos(theta), 100 + 60 * np.sin(theta)]).tolist()]})
    frames = frames_from_two_threads(backend, req)
    backend.close()
    arm = [f[:, :96].astype(float) for f in frames]
    assert arm[0].std() > 10 and np.array_equal(arm[0], arm[1])
