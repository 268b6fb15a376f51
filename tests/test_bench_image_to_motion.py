"""Tests of the image-to-motion benchmark (thesis 5.6) and its posterior optimization helpers."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from iocgym.agents.posterior_optimization import (
    motion_covariance_basis, motion_scale, optimize_motion, pixel_cost, straight_line_motion,
)
from iocgym.benchmarks import get_benchmark
from iocgym.benchmarks.common import BenchmarkConfig
from iocgym.benchmarks.image_to_motion import (
    LetterRecognizer, arc_length_resample, merge_same_shape, nearest_neighbour_fill, occlusion_masks,
    best_cost_so_far, reference_motion_errors,
)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Small matrices: a single BLAS thread avoids oversubscribing a shared machine."""
    with threadpool_limits(1):
        yield


def test_straight_line_motion_is_a_joint_space_line():
    from iocgym.datasets.image_motion import motions_to_joints

    rng = np.random.default_rng(0)
    a, b = rng.uniform(-1, 1, (2, 7))
    q = motions_to_joints(straight_line_motion(a, b)[None], n_steps=50)[0]
    t = np.linspace(0, 1, 50)[:, None]
    np.testing.assert_allclose(q, a + t * (b - a), atol=1e-12)


def test_reference_motion_errors_by_hand():
    """Fig. 5.9's references on a 2-D toy: the mean motion of all training motions, and the oracle
    mean motion of each test letter's own label (test labels unseen in training are left out)."""
    train = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0]])  # overall mean (2/3, 4/3)
    train_labels = np.array(["a", "a", "b"])  # class means: a (1, 0), b (0, 4)
    test = np.array([[1.0, 0.0], [3.0, 4.0], [0.0, 0.0]])
    test_labels = np.array(["a", "b", "z"])  # "z" has no training letters
    out = reference_motion_errors(train, train_labels, test, test_labels)
    np.testing.assert_allclose(out["mean motion"], [np.hypot(1 / 3, 4 / 3), np.hypot(7 / 3, 8 / 3), np.hypot(2 / 3, 4 / 3)])
    np.testing.assert_allclose(out["class-mean motion"], [0.0, 3.0])  # "z" dropped
    none_known = reference_motion_errors(train, train_labels, test[:1], np.array(["q"]))
    assert set(none_known) == {"mean motion"}


def test_pixel_cost_and_cem_on_a_known_optimum():
    target = np.zeros((28, 28))
    target[10:18, 10:18] = 1.0
    draw = lambda m: np.clip(m[:, :1, None] * target[None], 0, 1)  # noqa: E731  (a 1-parameter "drawing")
    cost = pixel_cost(draw, target)
    m = np.zeros((3, 147))
    m[:, 0] = [0.0, 0.5, 1.0]
    np.testing.assert_allclose(cost(m), [64.0, 16.0, 0.0])
    # quadratic bowl with its minimum at 1: CEM from 0 moves towards it and never ends worse than its start
    c = np.linspace(1, 2, 147)
    res = optimize_motion(lambda X: np.sum(c * (X - 1.0) ** 2, axis=1), np.zeros(147), 1.0, n_samples=50,
                          n_iter=40, init_std=0.5, random_state=0)
    assert res.cost <= res.initial_cost and res.initial_cost == pytest.approx(np.sum(c))
    assert res.cost < 0.6 * res.initial_cost
    assert np.linalg.norm(res.motion - 1.0) < 0.8 * np.linalg.norm(np.zeros(147) - 1.0)
    assert res.cost_samples.shape == (40, 50) and res.mean_motions.shape == (41, 147)
    # latent search: decode maps a 2-D latent to motions
    dec = lambda Z: np.repeat(Z[:, :1], 147, axis=1)  # noqa: E731
    lat = optimize_motion(lambda X: np.sum((X - 1.0) ** 2, axis=1), np.zeros(2), 1.0, decode=dec, n_samples=20,
                          n_iter=20, init_std=0.5, random_state=0)
    assert lat.motion.shape == (147,) and lat.cost < 0.05 * lat.initial_cost


def test_best_cost_so_far_ends_at_the_runs_final_cost():
    """Fig. 5.12's curves: the best cost seen after each iteration, by brute force over the samples
    and proposal means, non-increasing, from the start's cost to the cost the run reports."""
    c = np.linspace(1, 2, 147)
    res = optimize_motion(lambda X: np.sum(c * (X - 1.0) ** 2, axis=1), np.zeros(147), 1.0, n_samples=20,
                          n_iter=15, init_std=0.5, random_state=3)
    curve = best_cost_so_far(res)
    assert curve.shape == (16,) and curve[0] == pytest.approx(res.initial_cost)
    for k in range(1, 16):
        assert curve[k] == min(res.cost_at_mean[: k + 1].min(), res.cost_samples[:k].min())
    assert np.all(np.diff(curve) <= 0) and curve[-1] == pytest.approx(res.cost)


def test_motion_covariance_basis_factors_the_shrunk_covariance():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((400, 6)) @ rng.standard_normal((6, 6))
    X[:, 5] = 2.0 * X[:, 0]  # collinear coefficients: the raw covariance is singular
    L = motion_covariance_basis(X, shrinkage=0.1)
    cov = np.cov(X.T)
    expected = 0.9 * cov + 0.1 * np.diag(X.std(axis=0) ** 2)
    np.testing.assert_allclose(L @ L.T, expected, rtol=1e-10, atol=1e-12)
    assert np.allclose(L, np.tril(L)) and np.all(np.diag(L) > 0)
    np.testing.assert_allclose(motion_scale(X), X.std(axis=0))
    for bad, match in ((X[:1], "n >= 2"), (np.ones((5, 3)), "identical"), (np.full((5, 3), np.nan), "finite")):
        with pytest.raises(ValueError, match=match):
            motion_covariance_basis(bad)
    with pytest.raises(ValueError, match="shrinkage"):
        motion_covariance_basis(X, shrinkage=0.0)


def test_optimize_motion_with_a_basis():
    rng = np.random.default_rng(1)
    d = 12
    scale = rng.uniform(0.5, 2.0, d)
    bowl = lambda X: np.sum((X - 1.0) ** 2, axis=1)  # noqa: E731
    # a diagonal basis is the per-coordinate scale: the same samples, the same result
    a = optimize_motion(bowl, np.zeros(d), scale, n_samples=20, n_iter=10, random_state=3)
    b = optimize_motion(bowl, np.zeros(d), np.diag(scale), n_samples=20, n_iter=10, random_state=3)
    np.testing.assert_allclose(b.mean_motions, a.mean_motions, rtol=1e-12, atol=1e-12)
    assert b.cost == pytest.approx(a.cost)
    # a narrow rotated valley, cost (x - x*)^T H (x - x*): in the basis L = H^(-1/2) it is a round bowl
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    H = Q @ np.diag(np.geomspace(1.0, 1e4, d)) @ Q.T
    L = Q @ np.diag(np.geomspace(1.0, 1e4, d) ** -0.5)
    x_star = L @ rng.standard_normal(d)  # a typical point of the basis' Gaussian
    valley = lambda X: np.einsum("ni,ij,nj->n", X - x_star, H, X - x_star)  # noqa: E731
    search = dict(n_samples=50, n_iter=60, init_std=1.0, random_state=0)
    whitened = optimize_motion(valley, np.zeros(d), L, **search)
    marginal = optimize_motion(valley, np.zeros(d), np.sqrt(np.sum(L**2, axis=1)), **search)  # same marginal sd
    assert whitened.cost < 1e-3 * whitened.initial_cost
    assert whitened.cost < 1e-2 * marginal.cost
    for bad, match in ((np.ones((d, d + 1)), r"\(12, 12\)"), (np.zeros((d, d)), "full rank"),
                       (np.full((d, d), np.inf), "full rank")):
        with pytest.raises(ValueError, match=match):
            optimize_motion(bowl, np.zeros(d), bad)


def test_posterior_win_rows_count_means_and_seed_pairs():
    from types import SimpleNamespace

    from iocgym.benchmarks.image_to_motion import _posterior_win_rows

    def results(costs):
        return [SimpleNamespace(cost=c) for c in costs]

    # symbol a: lower mean (2 < 3) and 2 of 3 runs lower; symbol b: higher mean, 1 of 3 runs lower
    runs = {"a": {"vae": results([1.0, 4.0, 1.0]), "line": results([2.0, 3.0, 4.0])},
            "b": {"vae": results([9.0, 9.0, 0.5]), "line": results([1.0, 1.0, 1.0])}}
    beyond = "{} beyond the 95% interval (Welch t over the CEM runs)"
    rows = {r["metric"]: (r["value"], r["n"]) for r in _posterior_win_rows(runs, "vae", "line")}
    # neither difference is beyond the noise: a -1 with sds 1.73 and 1, b +5.17 with sds 4.91 and 0
    assert rows == {"symbols with lower final cost": (1.0, 2), "index-paired runs with lower final cost": (3.0, 6),
                    "symbols with " + beyond.format("lower final cost"): (0.0, 2),
                    "symbols with " + beyond.format("higher final cost"): (0.0, 2)}
    # on the env's pixel error of the final motions instead: b both ways, a in 1 run; b's
    # difference -1 has no spread (beyond any interval), a's +1.67 (sds 3.51, 0.58) is within
    executed = {"a": {"vae": np.array([5.0, 2.0, 9.0]), "line": np.array([4.0, 3.0, 4.0])},
                "b": {"vae": np.array([0.0, 0.0, 0.0]), "line": np.array([1.0, 1.0, 1.0])}}
    rows = {r["metric"]: (r["value"], r["n"]) for r in _posterior_win_rows(runs, "vae", "line", executed)}
    assert rows == {"symbols with lower env pixel SSE": (1.0, 2), "index-paired runs with lower env pixel SSE": (4.0, 6),
                    "symbols with " + beyond.format("lower env pixel SSE"): (1.0, 2),
                    "symbols with " + beyond.format("higher env pixel SSE"): (0.0, 2)}
    # a clear loss on one symbol is counted as higher; one CEM run per symbol gives no interval rows
    runs["a"] = {"vae": results([10.0, 11.0, 12.0]), "line": results([1.0, 2.0, 3.0])}
    rows = {r["metric"]: r["value"] for r in _posterior_win_rows(runs, "vae", "line")}
    assert rows["symbols with " + beyond.format("higher final cost")] == 1.0
    single = {s: {m: res[:1] for m, res in v.items()} for s, v in runs.items()}
    assert len(_posterior_win_rows(single, "vae", "line")) == 2


def test_arc_length_resample_removes_timing():
    # a half circle walked with two speed profiles resamples to the same equal-angle points
    t = np.linspace(0, 1, 2000)
    circle = lambda a: np.stack([np.cos(a), np.sin(a)], axis=-1)  # noqa: E731
    out = arc_length_resample(np.stack([circle(np.pi * t**2), circle(np.pi * t)]), n=37)
    expected = circle(np.linspace(0, np.pi, 37))
    np.testing.assert_allclose(out[0], expected, atol=1e-5)
    np.testing.assert_allclose(out[1], expected, atol=1e-5)


def test_path_oracles_linear_and_kernel_readers():
    """Motions a known function of the shape (circles of radius r): the linear reader recovers
    the linear part exactly, only the kernel reader the nonlinear part."""
    from types import SimpleNamespace

    from iocgym.benchmarks.image_to_motion import _path_oracles

    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 40)

    def split(n):
        r = rng.uniform(0.5, 1.5, n)
        paths = r[:, None, None] * np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], axis=-1)
        return r, SimpleNamespace(paths=paths, groups=np.arange(n))

    (r, train), (rt, test) = split(240), split(60)
    for motions in (lambda x: np.column_stack([x, -2 * x]), lambda x: np.sin(4 * x)[:, None]):
        train.motions, test.motions = motions(r), motions(rt)
        out = _path_oracles(train, test)
        assert set(out) == {"timed path", "shape only", "shape only, kernel ridge"}
        lin, krr = out["shape only"][0].mean(), out["shape only, kernel ridge"][0].mean()
        if test.motions.shape[1] == 2:  # linear in the shape: ridge is exact up to its penalty
            assert lin < 0.01 * np.abs(test.motions).mean()
        else:  # sin(4 r): the coordinates are linear in r, so no linear reader beats the best line in r
            A = np.column_stack([np.ones_like(rt), rt])
            best_line = np.abs(A @ np.linalg.lstsq(A, test.motions[:, 0], rcond=None)[0] - test.motions[:, 0]).mean()
            assert krr < 0.1 * best_line, (krr, best_line)
            assert "gamma" in out["shape only, kernel ridge"][1]


def test_occlusion_masks_cover_one_quadrant():
    masks, quad = occlusion_masks(40, np.random.default_rng(1))
    assert masks.shape == (40, 28, 28) and masks.dtype == bool
    assert np.all((~masks).sum(axis=(1, 2)) == 196)
    for m, q in zip(masks, quad):
        r, c = divmod(int(q), 2)
        assert not m[14 * r:14 * r + 14, 14 * c:14 * c + 14].any()


def test_nearest_neighbour_fill_equals_brute_force_and_keeps_the_observed_pixels():
    rng = np.random.default_rng(3)
    library = rng.random((50, 28, 28), dtype=np.float32)
    images = rng.random((25, 28, 28), dtype=np.float32)
    images[:5] = library[[7, 3, 30, 30, 49]]  # exact members are found whatever quadrant is hidden
    masks, _ = occlusion_masks(len(images), rng)
    before = images.copy()
    filled = nearest_neighbour_fill(images, masks, library)
    np.testing.assert_array_equal(images, before)
    for img, m, out in zip(images, masks, filled):
        best = library[np.argmin([np.sum((lib[m] - img[m]) ** 2) for lib in library])]
        np.testing.assert_array_equal(out[m], img[m])
        np.testing.assert_array_equal(out[~m], best[~m])
    np.testing.assert_array_equal(filled[:5], library[[7, 3, 30, 30, 49]])
    with pytest.raises(ValueError, match="library"):
        nearest_neighbour_fill(images, masks, library[:, :20])


def test_same_shape_merge():
    np.testing.assert_array_equal(merge_same_shape(np.array(["c", "C", "O", "0", "o", "a", "A", "I", "l", "S", "2"])),
                                  ["c", "c", "o", "o", "o", "a", "A", "l", "l", "s", "2"])


def test_recognizer_tells_shifted_shapes_apart_and_validates_input():
    rng = np.random.default_rng(0)

    def shapes(n):
        imgs, labels = np.zeros((n, 28, 28), np.float32), []
        for i in range(n):
            k, (dr, dc) = i % 3, rng.integers(-3, 4, 2)
            if k == 0:
                imgs[i, 6 + dr:22 + dr, 13 + dc:15 + dc] = 1  # vertical bar
            elif k == 1:
                imgs[i, 13 + dr:15 + dr, 6 + dc:22 + dc] = 1  # horizontal bar
            else:
                rr, cc = np.mgrid[:28, :28]
                imgs[i] = (np.abs(np.hypot(rr - 14 - dr, cc - 14 - dc) - 7) < 1.2).astype(np.float32)  # ring
            labels.append(("lI"[i % 2], "h", "oO"[i % 2])[k])  # l/I and o/O are one class each
        return imgs, np.array(labels)

    X, y = shapes(60)
    rec = LetterRecognizer(n_epochs=12, random_state=0).fit(X, y)
    assert rec.classes_.tolist() == ["h", "l", "o"]
    Xt, yt = shapes(30)
    assert rec.score(Xt, yt) > 0.9
    with pytest.raises(ValueError, match="shape"):
        rec.fit(X[:, :20], y)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, uji_v1_dir):
    out = tmp_path_factory.mktemp("image-to-motion")
    return get_benchmark("image-to-motion").run(BenchmarkConfig(out=out, quick=True, progress=False)), out


def test_quick_run(quick_run):
    result, out = quick_run
    with open(out / "table.csv") as fh:
        rows = list(csv.DictReader(fh))
    methods = {r["method"] for r in rows if r["metric"] == "test motion error"}
    assert {"assoc-vae", "gmm-full", "gmm-diag", "gmm-full-pca", "gmm-diag-pca", "mean motion"} <= methods
    for r in rows:
        assert np.isfinite(float(r["value"])), r
    for name in ("fig5_6_bic.png", "fig5_7_latent_walk.png", "fig5_9_motion_error.png", "fig5_10_occlusion.png",
                 "fig5_11_posterior_images.png", "fig5_12_posterior_costs.png"):
        assert (out / name).stat().st_size > 5_000, name
    assert "val_image_to_motion_mse" in (out / "grid.md").read_text()
    gmm_note = next(n for n in result.notes if n.startswith("GMMs:"))
    assert "gmm-diag [2, 5]->" in gmm_note and "gmm-diag 1 x 20" in gmm_note and "EM short of its tolerance" in gmm_note
    # the selected model is saved (the studio's assoc-vae backend loads it)
    from iocgym.agents.assoc_vae import AssocVAE

    vae = AssocVAE.load(out / "assoc_vae.pt")
    row = next(r for r in result.rows if r["method"] == "assoc-vae" and r["metric"] == "test motion error")
    assert f"latent {vae.latent_dim}," in row["case"]
    assert vae.predict(np.zeros((1, 28, 28), np.float32)).shape == (1, 147)
    post = [r for r in result.rows if r["figure"] == "5.12" and r["metric"].startswith("writing cost")]
    searches = ("assoc-vae full", "assoc-vae latent", "assoc-vae conv full", "assoc-vae conv latent")
    assert {r["method"] for r in post} == {"straight-line", *searches}
    initial = {(r["method"], r["case"]): r["value"] for r in post if "initial" in r["metric"]}
    final = {(r["method"], r["case"]): r["value"] for r in post if "final" in r["metric"]}
    assert initial and initial.keys() == final.keys()
    # CEM keeps the best sample: the final cost never exceeds the cost of the initial guess
    assert all(final[k] <= initial[k] + 1e-9 for k in final)
    # every final motion is also executed in the env, and the wins counted on that pixel error too
    executed = {(r["method"], r["case"]) for r in result.rows if r["metric"] == "pixel SSE executed in the env (final motion)"}
    assert executed == set(final)
    wins = {(r["method"], r["metric"]): r["n"] for r in result.rows if r["case"] == "vs straight-line"}
    assert wins == {(m, f"{w} {what}"): 1 for m in searches for w in ("symbols with lower", "index-paired runs with lower")
                    for what in ("final cost", "env pixel SSE")}
    # the letter the robot writes: the drawn motion's class kept, for the thesis's model and the others
    written = [r for r in result.rows if r["case"].startswith("the letter the recovered motion writes")]
    assert {r["method"] for r in written} >= {"assoc-vae", "assoc-vae, conv image encoder"}
    fractions = [r["value"] for r in result.rows if "fraction" in r["metric"]]
    assert fractions and all(0.0 <= f <= 1.0 for f in fractions)
    # the occlusion-trained model (option occlusion_weight, default 3) has its error, ratio and class-kept rows
    occ = {r["metric"] for r in result.rows if r["method"].startswith("assoc-vae, occlusion-trained encoder (weight 3)")}
    assert {"test motion error", "error ratio", "class kept (fraction)"} <= occ
    # and the mean of that model and one more seed (option occlusion_members, quick 2)
    ens = {r["metric"] for r in result.rows if r["method"] == "assoc-vae, occlusion-trained encoder (weight 3), mean of 2 seeds"}
    assert {"test motion error", "error ratio", "class kept (fraction)", "fit time (s)"} <= ens
    # the conv-image-encoder model (option conv_encoder, default true) is scored the same way
    conv = {r["metric"] for r in result.rows if r["method"] == "assoc-vae, conv image encoder"}
    assert {"test motion error", "error ratio", "class kept (fraction)", "fit time (s)"} <= conv
    conv_occ = {r["metric"] for r in result.rows
                if r["method"] == "assoc-vae, conv image encoder, occlusion-trained (weight 3)"}
    assert {"test motion error", "error ratio", "class kept (fraction)", "fit time (s)"} <= conv_occ


def test_bad_options(tmp_path):
    module = get_benchmark("image-to-motion")
    with pytest.raises(ValueError, match="unknown image-to-motion option"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"latent": "2"}))
    with pytest.raises(ValueError, match="novel symbol"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"symbols": "circle"}))
    for bad in ("-1", "lots"):
        with pytest.raises(ValueError, match="occlusion_weight must be a number >= 0"):
            module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"occlusion_weight": bad}))
    for bad in (0, "two", 1.5, True):
        with pytest.raises(ValueError, match="occlusion_members must be an integer >= 1"):
            module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"occlusion_members": bad}))
    with pytest.raises(ValueError, match="image_encoder must be one of mlp, conv"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"image_encoder": "cnn"}))
    for bad in (0, "all", "two", 1.5):
        with pytest.raises(ValueError, match="posterior_seeds must be a positive integer"):
            module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"posterior_seeds": bad}))
    for key in ("conv_encoder", "posterior_gmms"):
        with pytest.raises(ValueError, match=f"{key} must be true or false"):
            module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={key: "maybe"}))
    with pytest.raises(ValueError, match="ImageToMotion"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, agents=["assoc-vae", "svr"]))
    with pytest.raises(ValueError, match="posterior_proposal must be one of correlated, diagonal, got 'full'"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"posterior_proposal": "full"}))
    with pytest.raises(ValueError, match="split must be one of origin, writer, got 'letter'"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"split": "letter"}))
    assert module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"split": "writer"},
                                      dry_run=True)) is None


def test_occluded_letter_count_option():
    from iocgym.benchmarks.image_to_motion import _count_or_all

    assert _count_or_all("all", "n_occluded") is None
    assert _count_or_all(300, "n_occluded") == 300 and _count_or_all("12", "n_occluded") == 12
    for bad in (0, -3, 2.5, "many", True, None):
        with pytest.raises(ValueError, match="n_occluded must be a positive integer or 'all'"):
            _count_or_all(bad, "n_occluded")
