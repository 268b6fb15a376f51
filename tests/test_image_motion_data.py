"""The 5.6.1 image / Baxter joint-motion generator: kinematics, iLQR, RBF fit, images, cache."""

from __future__ import annotations

import json

import numpy as np
import pytest

from iocgym.core import baxter_kinematics as bk
from iocgym.core.lqr import ilqr
from iocgym.datasets import image_motion as im
from iocgym.datasets.uji import load_uji


def _circle(n: int = 120) -> np.ndarray:
    a = np.linspace(0.5 * np.pi, 2.3 * np.pi, n)
    return np.stack([np.cos(a), 0.8 * np.sin(a)], axis=1)


@pytest.fixture(scope="module")
def uji_singles(uji_v1_dir):
    chars = im.single_stroke_characters(load_uji(1, root=uji_v1_dir))
    # a spread of letters and digits with corners, loops and long strokes
    picked = []
    for label in "aBmSW26":
        picked.append(next(c for c in chars if c.label == label))
    return picked


# ---------------------------------------------------------------- kinematics


def test_jacobian_matches_finite_differences_of_forward_kinematics():
    rng = np.random.default_rng(0)
    q = rng.uniform(bk.JOINT_RANGE[:, 0], bk.JOINT_RANGE[:, 1], size=(5, 7))
    p, z, J = bk.tool_pose_jacobian(q, "left", 0.12)
    T = bk.dh_forward_kinematics(q, "left", 0.12)
    np.testing.assert_allclose(p, T[:, :3, 3], atol=1e-14)
    np.testing.assert_allclose(z, T[:, :3, 2], atol=1e-14)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        Tp, Tm = bk.dh_forward_kinematics(q + dq, "left", 0.12), bk.dh_forward_kinematics(q - dq, "left", 0.12)
        np.testing.assert_allclose(J[:, :3, i], (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * eps), atol=1e-8)
        # angular velocity: dz/dq_i = w_i x z
        dz = (Tp[:, :3, 2] - Tm[:, :3, 2]) / (2 * eps)
        np.testing.assert_allclose(np.cross(J[:, 3:, i], z), dz, atol=1e-8)


def test_envs_module_reexports_the_core_kinematics():
    from iocgym.envs import baxter_model

    assert baxter_model.dh_forward_kinematics is bk.dh_forward_kinematics
    np.testing.assert_array_equal(baxter_model.JOINT_RANGE, bk.JOINT_RANGE)


def test_dls_ik_reaches_the_writing_area_with_the_pen_down():
    u, v = np.meshgrid(np.linspace(-0.06, 0.06, 4), np.linspace(-0.06, 0.06, 4))
    targets = im.surface_to_base(np.stack([u.ravel(), v.ravel()], axis=1))
    q, err = bk.dls_ik(targets, -im.SURFACE_NORMAL, im.Q_CENTER, "left", im.PEN_LENGTH)
    T = bk.dh_forward_kinematics(q, "left", im.PEN_LENGTH)
    assert np.abs(T[:, :3, 3] - targets).max() < 1e-8
    np.testing.assert_allclose(T[:, :3, 2], np.broadcast_to(-im.SURFACE_NORMAL, (16, 3)), atol=1e-8)
    assert np.all(q >= bk.JOINT_RANGE[:, 0]) and np.all(q <= bk.JOINT_RANGE[:, 1])


def test_surface_frame_round_trip_and_orientation():
    uv = np.random.default_rng(1).normal(size=(10, 2)) * 0.05
    p = im.surface_to_base(uv, 0.003)
    back, h = im.base_to_surface(p)
    np.testing.assert_allclose(back, uv, atol=1e-15)
    np.testing.assert_allclose(h, 0.003, atol=1e-15)
    # right-handed: u x v = normal
    np.testing.assert_allclose(np.cross(im.SURFACE_U, im.SURFACE_V), im.SURFACE_NORMAL)


# ---------------------------------------------------------------- iLQR and RBF


def _tracking_rmse(Q: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tip = bk.dh_forward_kinematics(Q, "left", im.PEN_LENGTH)[..., :3, 3]
    uv, h = im.base_to_surface(tip)
    return np.sqrt(np.mean(np.sum((uv - refs) ** 2, axis=-1), axis=-1)), np.abs(h).max(axis=-1)


def test_ilqr_path_reproduces_uji_letters_within_1mm(uji_singles):
    raw = np.stack([im.letter_reference(c.strokes[0], rbf_filter=False) for c in uji_singles])
    refs = np.stack([im.letter_reference(c.strokes[0]) for c in uji_singles])
    Q, info = im.joint_ilqr(refs)
    rmse, height = _tracking_rmse(Q, refs)
    assert rmse.max() < 1e-3, rmse
    assert height.max() < 1e-3
    # also against the letter before the RBF projection of the reference
    rmse_raw, _ = _tracking_rmse(Q, raw)
    assert rmse_raw.max() < 1e-3, rmse_raw
    # the effort term did work: the optimized cost is below the IK initialization's
    assert np.all(info["cost"] < info["cost_ik"])


def test_ilqr_cost_is_what_the_docstring_says_and_matches_generic_ilqr():
    """Our batched analytic iLQR vs the generic finite-difference core.lqr.ilqr on one letter."""
    T = 25
    ref = im.letter_reference(_circle(), n_steps=T, rbf_filter=False)
    w = im.ILQRWeights()
    Q, info = im.joint_ilqr(ref[None], w, max_iter=30, tol=1e-9)
    # independent evaluation of the stated cost on our result
    dt = im.DURATION / (T - 1)
    targets = im.surface_to_base(ref)
    q_ik, _ = bk.dls_ik(targets, -im.SURFACE_NORMAL, im.Q_CENTER, "left", im.PEN_LENGTH, iters=60)
    v_ik = np.diff(q_ik, axis=0) / dt
    Tm = bk.dh_forward_kinematics(Q[0], "left", im.PEN_LENGTH)
    v_all = np.vstack([v_ik[:1], np.diff(Q[0], axis=0) / dt])  # the initial velocity is fixed at the IK one
    u = np.diff(v_all, axis=0) / dt
    Wu = w.effort * im.INERTIA_CENTER
    cost = 0.5 * (w.position**2 * np.sum((Tm[:, :3, 3] - targets) ** 2)
                  + w.orientation**2 * np.sum((Tm[:, :3, 2] + im.SURFACE_NORMAL) ** 2)
                  + np.sum((u @ Wu.T) ** 2) + w.terminal_velocity**2 * np.sum(v_all[-1] ** 2)
                  + w.posture**2 * np.sum((Q[0] - q_ik) ** 2))
    assert cost == pytest.approx(info["cost"][0], rel=1e-6)
    np.testing.assert_allclose(Q[0, 0], q_ik[0], atol=1e-12)

    # the same problem through core.lqr.ilqr (central finite differences)
    x0 = np.concatenate([q_ik[0], v_ik[0]])
    U0 = np.diff(np.vstack([v_ik[:1], v_ik]), axis=0) / dt

    def dyn(X, U):
        vel = X[:, 7:] + dt * U
        return np.concatenate([X[:, :7] + dt * vel, vel], axis=1)

    def track(X, tg):
        F = bk.dh_forward_kinematics(X[:, :7], "left", im.PEN_LENGTH)
        return np.concatenate([w.position * (F[:, :3, 3] - tg), w.orientation * (F[:, :3, 2] + im.SURFACE_NORMAL)], axis=1)

    def posture(X, qr):
        return w.posture * (X[:, :7] - qr)

    res = ilqr(dyn, lambda X, U: np.concatenate([track(X, targets[:-1]), U @ Wu.T, posture(X, q_ik[:-1])], axis=1), x0,
               U0, terminal_residual=lambda X: np.concatenate([track(X, targets[-1:]), w.terminal_velocity * X[:, 7:],
                                                               posture(X, q_ik[-1:])], axis=1),
               max_iter=30, tol=1e-9)
    assert res.cost < info["cost_ik"][0]
    # both are local methods from the same start: the optima agree closely
    assert info["cost"][0] <= 1.01 * res.cost
    assert info["cost"][0] == pytest.approx(res.cost, rel=0.05)


def test_rbf_fit_reconstructs_the_joint_motion_within_1e3_rad(uji_singles):
    refs = np.stack([im.letter_reference(c.strokes[0]) for c in uji_singles])
    Q, _ = im.joint_ilqr(refs)
    motions = im.joints_to_motions(Q)
    assert motions.shape == (len(refs), im.MOTION_DIM)
    back = im.motions_to_joints(motions)
    # the ridge fit (MOTION_RIDGE) gives up the nearly invisible direction of the basis: the
    # trajectory stays within 1e-3 rad RMS (measured ~1e-4) and 5e-3 rad at worst (measured
    # ~3.5e-3, at the first time step, on 67 UJI letters); exact least squares is within 1e-3 max
    assert np.sqrt(np.mean((back - Q) ** 2, axis=(1, 2))).max() < 1e-3
    assert np.abs(back - Q).max() < 5e-3
    exact = im.joints_to_motions(Q, ridge=0.0)
    assert np.abs(im.motions_to_joints(exact) - Q).max() < 1e-3
    # ... and it keeps the coefficients near the posture: each RBF weight of joint j is close to
    # the joint's values (the RBFs are local), the linear term small; plain least squares swings
    # by radians along the direction the trajectory hardly sees
    center = np.concatenate([np.append(np.full(im.N_RBF, q), 0.0) for q in im.Q_CENTER])
    excursion = np.abs(Q - im.Q_CENTER).max()
    assert np.abs(motions - center).max() < 2.5 * excursion < np.abs(exact - center).max()
    with pytest.raises(ValueError, match="ridge"):
        im.joints_to_motions(Q, ridge=-1.0)
    # joint-major layout: motion[j*21:(j+1)*21] evaluates to joint j
    Phi = im.rbf_basis().features(im.N_STEPS)
    np.testing.assert_allclose(Phi @ motions[0, 3 * 21:4 * 21], back[0, :, 3], atol=1e-12)


def test_rbf_fit_of_a_synthetic_letter_without_uji():
    refs = im.letter_reference(_circle())[None]
    Q, _ = im.joint_ilqr(refs)
    rmse, height = _tracking_rmse(Q, refs)
    assert rmse[0] < 1e-3 and height[0] < 1e-3
    back = im.motions_to_joints(im.joints_to_motions(Q))
    assert np.sqrt(np.mean((back - Q) ** 2)) < 1e-3 and np.abs(back - Q).max() < 5e-3


# ---------------------------------------------------------------- pairs, images, splits


def test_generate_pairs_images_come_from_the_motion_path():
    strokes = [_circle(), im.novel_symbol_paths()["triangle"][0], im.novel_symbol_paths()["Sigma"][0]]
    pairs = im.generate_pairs(strokes, labels=["o", "t", "S"])
    assert pairs.images.shape == (3, 28, 28) and pairs.images.dtype == np.float32
    assert pairs.images.min() >= 0 and pairs.images.max() <= 1 and pairs.images.max() > 0.9
    np.testing.assert_array_equal(im.draw_images(pairs.motions), pairs.images)
    np.testing.assert_allclose(im.motions_to_paths(pairs.motions), pairs.paths, atol=1e-15)
    # the path is the letter: within 1 mm RMSE of the reference, on the surface
    assert np.sqrt(np.mean(np.sum((pairs.paths - pairs.references) ** 2, -1), -1)).max() < 1e-3
    assert np.abs(im.surface_deviation(pairs.motions)).max() < 1e-3
    # the image of the reference letter itself, through the same pipeline, is nearly the same
    ref_images = im.paths_to_images(pairs.references)
    assert np.mean((ref_images - pairs.images) ** 2) < 2e-3


def test_split_keeps_groups_whole_and_save_load_round_trip(tmp_path):
    n = 30
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(10), 3)
    pairs = im.ImageMotionPairs(rng.random((n, 28, 28)), rng.normal(size=(n, 147)), np.repeat(list("ab"), 15),
                                np.array(["w01"] * n), groups, rng.normal(size=(n, 5, 2)))
    train, test = pairs.split(0.2, seed=3)
    assert len(train) + len(test) == n and len(test) > 0
    assert not set(train.groups) & set(test.groups)
    assert set(test.labels) == {"a", "b"}
    path = pairs.save(tmp_path / "p.npz")
    back = im.ImageMotionPairs.load(path)
    for name in ("images", "motions", "labels", "writers", "groups", "paths", "references", "augmented"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pairs, name))
    # as numpy.savez: ".npz" is appended to another suffix (it had written an npz named p.txt)
    assert pairs.save(tmp_path / "p.txt") == tmp_path / "p.txt.npz" and not (tmp_path / "p.txt").exists()
    (tmp_path / "bad.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        im.ImageMotionPairs.load(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="motions"):
        im.ImageMotionPairs(pairs.images, pairs.motions[:, :10], pairs.labels, pairs.writers, pairs.groups, pairs.paths)


def test_pen_down_strokes_equal_a_brute_force_scan():
    rng = np.random.default_rng(2)
    for _ in range(20):
        h = rng.choice([-0.002, 0.0, 0.001, 0.002, 0.01], size=rng.integers(1, 30))
        path = rng.normal(size=(len(h), 2))
        runs, current = [], []
        for point, height in zip(path, h):  # a run ends at the first point at or above the threshold
            if height < 0.0015:
                current.append(point)
            elif current:
                runs.append(np.array(current))
                current = []
        runs += [np.array(current)] if current else []
        got = im.pen_down_strokes(path, h, 0.0015)
        assert len(got) == len(runs) and all(np.array_equal(a, b) for a, b in zip(got, runs))


def _sweep_motion(lift: float) -> np.ndarray:
    """The centre posture with joint 1 swept (a line on the surface) and joint 2 turned by ``lift`` (rad)
    over the motion (negative: the pen rises, to 2.8 cm at -0.05)."""
    coef = np.repeat(im.Q_CENTER[:, None], im.N_RBF + 1, axis=1)
    coef[:, im.N_RBF] = 0.0  # the linear feature: q(t) = Q_CENTER + t * slope
    coef[0, im.N_RBF], coef[1, im.N_RBF] = 0.3, lift
    return coef.reshape(-1)


def test_pen_down_drawing_and_the_writing_cost_leave_out_a_lifted_pen():
    """The posterior search had scored ink drawn by a pen centimetres above the board."""
    motions = np.stack([_sweep_motion(0.0), _sweep_motion(-0.05)])
    heights = im.surface_deviation(motions)
    assert np.abs(heights[0]).max() < 1e-4 and heights[1].max() > 0.02  # on the surface / lifted by 2 cm
    everywhere = im.draw_images(motions)
    pen_down = im.draw_images(motions, ink_threshold=im.INK_THRESHOLD)
    np.testing.assert_array_equal(pen_down[0], everywhere[0])  # on the surface every point inks
    # lifted: only the start inks (the 5.6.1 pipeline scales the ink to the frame, so compare pixels, not ink mass)
    assert pen_down[1].sum() > 0 and np.abs(pen_down[1] - everywhere[1]).sum() > 10
    paths = im.motions_to_paths(motions)
    down = heights[1] < im.INK_THRESHOLD
    assert down[0] and not down[-1] and np.all(np.diff(down.astype(int)) <= 0)  # one run, from the start
    np.testing.assert_array_equal(pen_down[1], im.paths_to_images([[paths[1][down]]])[0])
    target = np.random.default_rng(0).random((28, 28))
    pressed = _sweep_motion(0.05)  # driven into the board: it inks, and its depth beyond the ink band costs
    assert im.surface_deviation(pressed[None]).min() < -0.02
    motions = np.vstack([motions, pressed[None]])
    heights = im.surface_deviation(motions)
    pixel = np.array([np.sum((img.astype(np.float64) - target) ** 2)
                      for img in im.draw_images(motions, ink_threshold=0.0015)])
    above = np.mean(np.maximum(heights, 0.0), axis=1)
    depth = np.mean(np.maximum(-heights - 0.0015, 0.0), axis=1)
    expected = pixel + 1000.0 * above + 1e5 * depth
    np.testing.assert_allclose(im.writing_cost(target)(motions), expected, rtol=1e-12)
    assert depth[0] == depth[1] == 0.0 and above[2] < 1e-6 and depth[2] > 0.005  # ~1 cm deep on average
    assert expected[1] > pixel[1] + 10  # lifted: 1.4 cm on average
    np.testing.assert_allclose(im.writing_cost(target, penetration_weight=0.0)(motions)[2], pixel[2] + 1000.0 * above[2],
                               rtol=1e-12)


def test_split_by_writer_holds_out_whole_writers():
    rng = np.random.default_rng(1)
    writers = np.repeat([f"w{i:02d}" for i in range(10)], 6)  # 10 writers x 2 letters x 3 copies of an original
    n = len(writers)
    pairs = im.ImageMotionPairs(rng.random((n, 28, 28)), rng.normal(size=(n, 147)), np.tile(np.repeat(list("ab"), 3), 10),
                                writers, np.repeat(np.arange(n // 3), 3), rng.normal(size=(n, 5, 2)))
    train, test = pairs.split(0.2, seed=4, by="writer")
    assert len(set(test.writers)) == 2 and not set(train.writers) & set(test.writers)
    assert len(train) + len(test) == n and not set(train.groups) & set(test.groups)
    assert set(test.labels) == set(train.labels) == {"a", "b"}  # every writer wrote every letter
    assert set(pairs.split(0.2, seed=4, by="writer")[1].writers) == set(test.writers)  # seeded
    assert any(set(pairs.split(0.2, seed=s, by="writer")[1].writers) != set(test.writers) for s in range(5, 10))
    assert len(set(pairs.split(0.01, by="writer")[1].writers)) == 1  # at least one writer
    assert len(set(pairs.split(0.99, by="writer")[0].writers)) == 1  # and one left to train on
    with pytest.raises(ValueError, match="at least two writers"):
        pairs.subset(pairs.writers == "w00").split(0.2, by="writer")
    unknown = im.ImageMotionPairs(pairs.images, pairs.motions, pairs.labels, np.where(writers == "w03", "", writers),
                                  pairs.groups, pairs.paths)
    with pytest.raises(ValueError, match="some pairs have none"):
        unknown.split(0.2, by="writer")
    with pytest.raises(ValueError, match="split by must be one of origin, writer"):
        pairs.split(0.2, by="label")


def test_bad_inputs_raise_value_errors():
    with pytest.raises(ValueError, match="single-stroke"):
        im.letter_reference([_circle(), _circle()])
    with pytest.raises(ValueError, match="does not move"):
        im.letter_reference(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="147"):
        im.motions_to_paths(np.zeros((2, 100)))
    with pytest.raises(ValueError, match="NaN"):
        im.draw_images(np.full((1, 147), np.nan))
    with pytest.raises(ValueError, match="n_per_char"):
        im.build_image_motion([], n_per_char=0)


def test_novel_symbols():
    nov = im.novel_symbols()
    assert tuple(nov) == im.NOVEL_SYMBOLS == ("square", "triangle", "moon", "Sigma", "script_d", "six", "seven")
    for name, img in nov.items():
        assert img.shape == (28, 28) and img.dtype == np.float32
        assert 0.05 < img.mean() < 0.5, name
    paths = im.novel_symbol_paths()
    assert len(paths["six"]) == 2 and len(paths["seven"]) == 2 and len(paths["square"]) == 1
    # the square's image has ink along its four sides and none in the middle
    sq = nov["square"]
    assert sq[13:15, 13:15].max() < 0.05 and sq[2:26, 3].mean() > 0.5


# ---------------------------------------------------------------- augmentation and the data set


def test_lognormal_perturbation_is_seeded_and_stays_close(uji_singles):
    stroke = uji_singles[0].strokes[0]
    pert = im.LognormalPerturbation().fit(stroke)
    assert pert.snr_db_ > 15
    a, b = pert.sample(3, rng=5), pert.sample(3, rng=5)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    from iocgym.datasets.letters import normalize_character
    from iocgym.datasets.trajectories import resample_curve

    def shape(s):
        return resample_curve(normalize_character([s])[0], 64)

    rms = lambda x, y: float(np.sqrt(np.mean(np.sum((x - y) ** 2, -1))))  # noqa: E731
    # the extraction reproduces the stroke's shape (within 10 % of its height, RMS)
    assert rms(pert.shape_, shape(stroke)) < 0.1
    # draws differ from the fit but keep its shape within max_deviation (the acceptance test)
    d = [rms(shape(s), pert.shape_) for s in a]
    assert all(1e-3 < x <= pert.max_deviation for x in d), d


def test_build_groups_augmentation_and_jobs(uji_v1_dir):
    chars = load_uji(1, root=uji_v1_dir, writers=["w01"])
    pairs = im.build_image_motion(chars, n_per_char=5, chars="c", seed=1, chunk_pairs=3)
    assert len(pairs) == 5 and set(pairs.labels) == {"c"}
    originals = ~pairs.augmented
    assert originals.sum() == 2  # w01 wrote "c" once in each of two sessions
    for g in np.unique(pairs.groups):
        m = pairs.groups == g
        assert originals[m].sum() == 1 and len(set(pairs.writers[m])) == 1
    assert sorted(np.bincount(pairs.groups).tolist()) == [2, 3]  # the 3 augmentations spread evenly
    again = im.build_image_motion(chars, n_per_char=5, chars="c", seed=1, n_jobs=2, chunk_pairs=3)
    np.testing.assert_array_equal(again.motions, pairs.motions)
    np.testing.assert_array_equal(again.groups, pairs.groups)


def test_cache_is_reused_and_invalidated_by_the_generator_version(uji_v1_dir, tmp_path, monkeypatch):
    calls = []
    real = im.build_image_motion

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(im, "build_image_motion", counting)
    kw = dict(n_per_char=1, chars="oS", seed=0, data_home=tmp_path, uji_root=uji_v1_dir)
    first = im.load_image_motion(**kw)
    assert len(calls) == 1 and len(first) == 2
    path = im.cache_path(1, "oS", 0, tmp_path)
    manifest = json.loads(path.with_suffix(".json").read_text())
    assert manifest["generator_version"] == im.GENERATOR_VERSION
    assert manifest["seed"] == 0 and manifest["n_pairs"] == 2 and manifest["n_per_char"] == 1
    second = im.load_image_motion(**kw)
    assert len(calls) == 1  # reused
    np.testing.assert_array_equal(second.motions, first.motions)
    monkeypatch.setattr(im, "GENERATOR_VERSION", im.GENERATOR_VERSION + "-changed")
    third = im.load_image_motion(**kw)
    assert len(calls) == 2  # stale manifest: generated again
    assert json.loads(path.with_suffix(".json").read_text())["generator_version"].endswith("-changed")
    np.testing.assert_array_equal(third.motions, first.motions)  # deterministic
    im.load_image_motion(**kw, refresh=True)
    assert len(calls) == 3


class _ScaledCopies:
    """A toy population augmenter (fit/synthesize): scaled copies of the first original's stroke."""

    def fit(self, characters):
        self.members_ = list(characters)
        return self

    def synthesize(self, label, n, rng=None):
        rng = np.random.default_rng(rng)
        first = self.members_[0].strokes[0]
        return [[first * (1.0 + 0.01 * rng.standard_normal())] for _ in range(n)]


def test_population_augmenter_assigns_samples_to_the_nearest_original(uji_v1_dir):
    chars = load_uji(1, root=uji_v1_dir, writers=["w01", "w02"])
    pairs = im.build_image_motion(chars, n_per_char=7, chars="o", seed=0, augmenter=_ScaledCopies())
    assert len(pairs) == 7 and pairs.augmented.sum() == 3
    first_group = pairs.groups[~pairs.augmented][0]
    # a scaled copy normalizes to the same letter as the first original: same group
    assert np.all(pairs.groups[pairs.augmented] == first_group)
    orig = pairs.images[(pairs.groups == first_group) & ~pairs.augmented][0]
    assert np.mean((pairs.images[pairs.augmented] - orig) ** 2) < 1e-3


def test_cli_generate_prints_throughput_and_reuses_the_cache(uji_v1_dir, tmp_path, monkeypatch, capsys):
    from iocgym.cli import main

    (tmp_path / "uji").mkdir()
    (tmp_path / "uji" / "v1").symlink_to(uji_v1_dir)
    monkeypatch.setenv("IOCGYM_DATA", str(tmp_path))
    args = ["data", "generate", "image-motion", "--n-per-char", "1", "--chars", "oz", "--quiet"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "2 image-motion pairs" in out and "pairs/s" in out and "generated in" in out
    assert main(args) == 0
    assert "reused the cache" in capsys.readouterr().out
    assert main(["data", "generate", "image-motion", "--n-per-char", "0"]) == 2
    assert "--n-per-char" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["garbage", "truncated", "nan"])
def test_corrupt_cache_next_to_a_valid_manifest_is_regenerated(uji_v1_dir, tmp_path, monkeypatch, damage):
    kw = dict(n_per_char=1, chars="o", seed=0, data_home=tmp_path, uji_root=uji_v1_dir)
    first = im.load_image_motion(**kw)
    path = im.cache_path(1, "o", 0, tmp_path)
    if damage == "garbage":
        path.write_bytes(b"PK\x03\x04garbage")
    elif damage == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        motions = first.motions.copy()
        motions[0, 0] = np.nan  # written around the constructor check, as a damaged file would be
        np.savez(path, images=first.images, motions=motions, labels=first.labels, writers=first.writers,
                 groups=first.groups, paths=first.paths)
    calls = []
    real = im.build_image_motion
    monkeypatch.setattr(im, "build_image_motion", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = im.load_image_motion(**kw)
    assert calls == [1] and again.meta["from_cache"] is False
    np.testing.assert_array_equal(again.motions, first.motions)
    third = im.load_image_motion(**kw)  # the regenerated cache is valid again
    assert calls == [1] and third.meta["from_cache"] is True


def test_non_object_manifest_is_treated_as_stale(uji_v1_dir, tmp_path):
    kw = dict(n_per_char=1, chars="o", seed=0, data_home=tmp_path, uji_root=uji_v1_dir)
    im.load_image_motion(**kw)
    im.cache_path(1, "o", 0, tmp_path).with_suffix(".json").write_text("[1, 2]")
    assert im.load_image_motion(**kw).meta["from_cache"] is False


def test_pairs_reject_non_finite_images_and_motions():
    rng = np.random.default_rng(0)
    args = [rng.random((2, 28, 28)), rng.normal(size=(2, 147)), ["a", "b"], ["w", "w"], [0, 1], np.zeros((2, 5, 2))]
    assert len(im.ImageMotionPairs(*args)) == 2
    bad = list(args)
    bad[0] = np.full((2, 28, 28), np.nan)
    with pytest.raises(ValueError, match="images contain NaN or inf"):
        im.ImageMotionPairs(*bad)
    bad = list(args)
    bad[1] = np.full((2, 147), np.inf)
    with pytest.raises(ValueError, match="motions contain NaN or inf"):
        im.ImageMotionPairs(*bad)


def test_the_throughput_benchmark_names_unknown_writers(uji_v1_dir, tmp_path):
    from iocgym.benchmarks import image_motion_data
    from iocgym.benchmarks.common import BenchmarkConfig

    with pytest.raises(ValueError, match=r"unknown UJI v1 writer\(s\) \['w99'\]; available: w01, w02"):
        image_motion_data.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                              options={"writers": "w01,w99", "uji_root": str(uji_v1_dir)}))
    assert not any(tmp_path.iterdir())  # refused before any work


def test_the_throughput_benchmark_reports_medians_of_interleaved_runs(uji_v1_dir, tmp_path, monkeypatch):
    """Each stage is run ``repeats`` times with 1 and with N workers in turn; the table gives the
    median seconds (here of known fake durations), pairs / median and the ratio to 1 worker."""
    from iocgym.benchmarks import image_motion_data
    from iocgym.benchmarks.common import BenchmarkConfig

    calls = []
    fake_seconds = iter([4.0, 1.0, 2.0, 3.0, 6.0, 2.0,  # originals: 1, 2, 1, 2, 1, 2 workers
                         10.0, 5.0, 30.0, 4.0, 20.0, 6.0])  # augmented

    class FakeTimer:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.seconds = next(fake_seconds)

    def fake_build(source, n_per_char, chars, seed, n_jobs, progress):
        calls.append(n_jobs)
        return list(range(12))  # 12 pairs

    monkeypatch.setattr(image_motion_data, "Timer", FakeTimer)
    monkeypatch.setattr("iocgym.datasets.image_motion.build_image_motion", fake_build)
    result = image_motion_data.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, n_jobs=2,
                                                   options={"repeats": 3, "uji_root": str(uji_v1_dir)}))
    assert calls == [1, 2] * 6
    got = {(r["stage"], r["workers"]): (r["seconds"], r["pairs/s"], r["speed-up"]) for r in result.rows}
    assert got == {("originals", 1): (4.0, 3.0, 1.0), ("originals", 2): (2.0, 6.0, 2.0),
                   ("augmented", 1): (20.0, 0.6, 1.0), ("augmented", 2): (5.0, 2.4, 4.0)}
    assert "median of 3 run(s)" in result.notes[0]


def test_cache_keys_on_the_uji_files_contents_not_their_folder(uji_v1_dir, tmp_path):
    """A copy of UJI with other contents gets its own set; an identical copy elsewhere shares it."""
    import shutil

    from iocgym.datasets.uji import V1_FILES, v1_digest

    same, other = tmp_path / "same", tmp_path / "other"
    shutil.copytree(uji_v1_dir, same)
    shutil.copytree(uji_v1_dir, other)
    text = (other / V1_FILES[0]).read_text()
    (other / V1_FILES[0]).write_text(text.replace(".PEN_DOWN\n", ".PEN_DOWN\n0 0\n", 1))  # one more point
    assert v1_digest(same) == v1_digest(uji_v1_dir) != v1_digest(other)
    kw = dict(n_per_char=1, chars="o", seed=0, data_home=tmp_path / "cache")
    first = im.load_image_motion(**kw, uji_root=uji_v1_dir)
    assert im.load_image_motion(**kw, uji_root=same).meta["from_cache"] is True
    changed = im.load_image_motion(**kw, uji_root=other)
    assert changed.meta["from_cache"] is False and changed.meta["uji_sha256"] == v1_digest(other)
    assert changed.meta["path"] != first.meta["path"]
    with pytest.raises(FileNotFoundError, match="UJI v1 files missing"):
        im.load_image_motion(**kw, uji_root=tmp_path / "nowhere")


@pytest.mark.parametrize("chars", ["", ["o"], "*"])
def test_load_refuses_empty_or_non_string_chars(chars, tmp_path):
    with pytest.raises(ValueError, match="chars must be a non-empty string"):
        im.load_image_motion(n_per_char=1, chars=chars, data_home=tmp_path)


@pytest.mark.parametrize("kwargs, match", [({"n_per_char": 3.7}, "n_per_char must be an integer >= 1"),
                                           ({"seed": True}, "seed must be an integer >= 0"),
                                           ({"seed": 1.9}, "seed must be an integer >= 0")])
def test_bad_sizes_and_seeds_never_reach_the_cache(kwargs, match, tmp_path):
    """The cache key is made from the checked values: 3.7 pairs had found the cached set of 3."""
    with pytest.raises(ValueError, match=match):
        im.cache_path(**{"n_per_char": 3, "chars": "o", "seed": 1, **kwargs}, data_home=tmp_path)


def test_pairs_copy_the_callers_arrays_check_paths_and_load_without_the_suffix(tmp_path):
    rng = np.random.default_rng(0)
    images, motions, paths = rng.random((2, 28, 28)), rng.normal(size=(2, 147)), np.zeros((2, 5, 2))
    pairs = im.ImageMotionPairs(images, motions, ["a", "b"], ["w", "w"], [0, 1], paths)
    images[0, 0, 0] = motions[0, 0] = paths[0, 0, 0] = 99.0
    assert pairs.images[0, 0, 0] != 99 and pairs.motions[0, 0] != 99 and pairs.references[0, 0, 0] == 0
    assert not np.shares_memory(pairs.paths, pairs.references)
    pairs.save(tmp_path / "pairs")
    np.testing.assert_array_equal(im.ImageMotionPairs.load(tmp_path / "pairs").motions, pairs.motions)
    with pytest.raises(ValueError, match="paths contain NaN or inf"):
        im.ImageMotionPairs(images, motions, ["a", "b"], ["w", "w"], [0, 1], np.full((2, 5, 2), np.nan))
    with pytest.raises(ValueError, match="test_fraction must be a number in"):
        pairs.split("0.2")


def test_a_split_by_origin_that_leaves_a_side_empty_is_refused():
    rng = np.random.default_rng(2)
    pairs = im.ImageMotionPairs(rng.random((8, 28, 28)), rng.normal(size=(8, 147)), np.repeat(list("abcd"), 2),
                                ["w"] * 8, np.repeat(np.arange(4), 2), rng.normal(size=(8, 5, 2)))  # one origin per label
    with pytest.raises(ValueError, match="leaves the test side empty"):
        pairs.split(0.2)
    with pytest.raises(ValueError, match="leaves the training side empty"):
        pairs.split(0.9)


def test_subset_selections_and_numpy_metadata(tmp_path):
    rng = np.random.default_rng(3)
    pairs = im.ImageMotionPairs(rng.random((4, 28, 28)), rng.normal(size=(4, 147)), list("abcd"), ["w"] * 4,
                                np.arange(4), rng.normal(size=(4, 5, 2)), meta={"n": np.int64(4), "v": np.ones(2)})
    assert len(pairs.subset([])) == 0 and len(pairs.subset(np.zeros(4, bool))) == 0
    assert list(pairs.subset([3, 0]).labels) == ["d", "a"]
    with pytest.raises(ValueError, match=r"subset indices must lie in \[-4, 4\)"):
        pairs.subset([7])
    back = im.ImageMotionPairs.load(pairs.save(tmp_path / "p.npz"))
    assert back.meta == {"n": 4, "v": [1.0, 1.0]}


# ---------------------------------------------------------------- independent truth: closed forms, origin ids


def _aug_pairs(n_groups_per_label=(5, 10), copies=4, seed=0):
    """Pairs of origin groups: one original (augmented False) plus ``copies - 1`` augmented copies each."""
    rng = np.random.default_rng(seed)
    labels, groups, writers = [], [], []
    g = 0
    for label, n_groups in zip("ab", n_groups_per_label):
        for _ in range(n_groups):
            labels += [label] * copies
            groups += [g] * copies
            writers += [f"w{g % 3:02d}"] * copies
            g += 1
    n = len(labels)
    augmented = np.tile([False] + [True] * (copies - 1), n // copies)
    return im.ImageMotionPairs(rng.random((n, 28, 28)), rng.normal(size=(n, 147)), labels, writers, groups,
                               rng.normal(size=(n, 5, 2)), augmented=augmented)


@pytest.mark.parametrize("fraction, per_label", [(0.2, {"a": 1, "b": 2}), (0.3, {"a": 2, "b": 3}), (0.01, {"a": 1, "b": 1})])
def test_split_by_origin_sends_every_copy_with_its_original(fraction, per_label):
    pairs = _aug_pairs()
    for seed in range(4):
        train, test = pairs.split(fraction, seed=seed)
        assert len(train) + len(test) == len(pairs)
        assert not set(train.groups) & set(test.groups)  # no origin on both sides
        for side in (train, test):
            originals = set(side.groups[~side.augmented])
            assert set(side.groups[side.augmented]) <= originals  # each copy's original is on its side
        # round(fraction * groups of the label), at least one and at most all but one
        got = {lab: len(set(test.groups[test.labels == lab])) for lab in "ab"}
        assert got == per_label, (seed, got)


def _eq_3_9_features(T=im.N_STEPS, M=im.N_RBF):
    """Normalized Gaussian RBFs on linspace(0, 1, M) centres, gamma = 1 / (2 spacing^2), plus the phase (eq. 3.9)."""
    t = np.linspace(0.0, 1.0, T)
    c = np.linspace(0.0, 1.0, M)
    g = np.exp(-((t[:, None] - c[None]) ** 2) / (2 * (1.0 / (M - 1)) ** 2))
    return np.column_stack([g / g.sum(axis=1, keepdims=True), t])


@pytest.mark.parametrize("ridge", [im.MOTION_RIDGE, 1e-2, 0.0])
def test_joints_to_motions_is_the_closed_form_ridge_towards_the_mean_posture(ridge):
    """w = (Phi'Phi + ridge I)^-1 Phi'(q - m), then m added to the 20 RBF weights, joint-major (module docstring)."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, im.N_STEPS)[:, None]
    joints = np.stack([im.Q_CENTER + 0.2 * np.sin(2 * np.pi * (t * rng.uniform(0.5, 2, 7) + rng.uniform(size=7)))
                       + rng.normal(0, 1e-3, (im.N_STEPS, 7)) for _ in range(3)])
    Phi = _eq_3_9_features()
    got = im.joints_to_motions(joints, ridge=ridge)
    for n in range(3):
        m = joints[n].mean(axis=0)
        if ridge > 0:
            w = np.linalg.solve(Phi.T @ Phi + ridge * np.eye(21), Phi.T @ (joints[n] - m))
        else:
            w = np.linalg.lstsq(Phi, joints[n] - m, rcond=None)[0]
        w[:im.N_RBF] += m
        np.testing.assert_allclose(got[n], w.T.reshape(-1), rtol=1e-6, atol=1e-7)  # gram cond. ~1e9 at 1e-5
        np.testing.assert_allclose(Phi @ got[n].reshape(7, 21).T, Phi @ w, atol=1e-9)


def test_letter_reference_samples_the_pen_at_equal_time_steps():
    """Without smoothing or the RBF filter, with as many steps as pen samples, the reference is the pen
    samples themselves, scaled so the larger side is LETTER_SIZE and centred: points bunched as the pen
    slowed stay bunched (equal time, not equal arc length)."""
    s = np.linspace(0.0, 1.0, 60) ** 2
    stroke = np.column_stack([s, 0.3 * s])  # extent 1 x 0.3
    ref = im.letter_reference(stroke, n_steps=60, smooth_sigma=0.0, rbf_filter=False)
    want = np.column_stack([0.1 * s - 0.05, 0.03 * s - 0.015])
    np.testing.assert_allclose(ref, want, atol=1e-15)
    half = im.letter_reference(stroke, n_steps=119, smooth_sigma=0.0, rbf_filter=False)
    np.testing.assert_allclose(half[::2], want, atol=1e-15)  # every second step is a pen sample
    np.testing.assert_allclose(half[1::2], (want[:-1] + want[1:]) / 2, atol=1e-15)  # and linear between


def test_single_stroke_characters_keep_one_stroke_samples_of_at_least_min_points():
    from iocgym.datasets import Character

    line = lambda k: np.column_stack([np.arange(k, dtype=float), np.zeros(k)])  # noqa: E731
    chars = [Character("a", "w01", 1, [line(5)]), Character("b", "w01", 1, [line(4)]),
             Character("c", "w01", 1, [line(6), line(6)]), Character("d", "w01", 1, [np.zeros((8, 2))])]
    assert [c.label for c in im.single_stroke_characters(chars)] == ["a"]
    assert [c.label for c in im.single_stroke_characters(chars, min_points=4)] == ["a", "b"]
