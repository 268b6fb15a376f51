import numpy as np
import pytest

from iocgym.datasets import load_uji
from iocgym.datasets.letters import normalize_character, render_image, resample_strokes, smooth_strokes


def test_normalize_centres_and_scales():
    strokes = [np.array([[10.0, 20.0], [30.0, 60.0]]), np.array([[20.0, 40.0]])]
    out = normalize_character(strokes, size=2.0)
    pts = np.concatenate(out)
    np.testing.assert_allclose((pts.min(0) + pts.max(0)) / 2, 0.0)
    assert np.isclose(np.ptp(pts, axis=0).max(), 2.0)
    np.testing.assert_allclose(np.ptp(pts, axis=0), [1.0, 2.0])  # aspect kept


def test_smoothing_preserves_a_straight_line_and_reduces_noise():
    x = np.linspace(0, 1, 100)
    line = np.column_stack([x, 2 * x])
    smooth = smooth_strokes([line], sigma=3.0)[0]
    np.testing.assert_allclose(smooth[15:-15], line[15:-15], atol=1e-9)
    noisy = line + np.random.default_rng(0).normal(0, 0.01, line.shape)
    assert np.abs(smooth_strokes([noisy], 3.0)[0] - line)[10:-10].mean() < np.abs(noisy - line)[10:-10].mean() / 2
    with pytest.raises(ValueError, match="sigma"):
        smooth_strokes([line], -1)


def test_render_horizontal_bar_matches_geometry():
    # A horizontal bar rendered with width 2 px: ink in the two central rows; its centre line
    # spans size - 2 margin - width = 22 px, the round caps add 1 px at each end.
    img = render_image([np.array([[0.0, 0.0], [1.0, 0.0]])], size=28, line_width=2.0, margin=2)
    assert img.shape == (28, 28) and img.min() >= 0 and img.max() <= 1
    rows = img.sum(axis=1)
    assert set(np.flatnonzero(rows > 1.0)) == {13, 14}
    cols = np.flatnonzero(img.sum(axis=0) > 0.5)
    assert cols.min() == 2 and cols.max() == 25
    assert np.isclose(img.sum(), 2.0 * 22 + np.pi * 1.0**2, rtol=0.05)  # area of the stroke


def test_render_real_uji_samples(uji_v1_dir):
    chars = load_uji(1, root=uji_v1_dir, writers=["w01"], labels=["l", "o", "a"])
    for c in chars:
        img = render_image(c.strokes)
        assert img.shape == (28, 28)
        assert 0 <= img.min() and img.max() <= 1.0 and img.max() > 0.9
        assert img[:1].sum() == 0 and img[-1:].sum() == 0 and img[:, :1].sum() == 0 and img[:, -1:].sum() == 0
        ink_rows = np.flatnonzero(img.sum(1) > 0)
        ink_cols = np.flatnonzero(img.sum(0) > 0)
        if c.label == "l":  # tall and thin: full height, narrow width
            assert ink_rows.max() - ink_rows.min() >= 22 and ink_cols.max() - ink_cols.min() < 14
    # the top of the image is the highest y: an "l" drawn upward still has ink near the top
    flipped = [np.column_stack([s[:, 0], -s[:, 1]]) for s in chars[0].strokes]
    assert not np.allclose(render_image(flipped), render_image(chars[0].strokes))


def test_resample_strokes_fixed_length(uji_v1_dir):
    c = load_uji(1, root=uji_v1_dir, writers=["w02"], labels=["x"])[0]
    out = resample_strokes(c.strokes, 64)
    assert [s.shape for s in out] == [(64, 2)] * c.n_strokes
    for s in out:
        seg = np.linalg.norm(np.diff(s, axis=0), axis=1)
        assert seg.std() / seg.mean() < 0.15


@pytest.mark.parametrize("size", [0, -1.0, np.nan, np.inf, "1", None, True])
def test_normalize_size_must_be_finite_and_positive(size):
    with pytest.raises(ValueError, match="size must be a finite number > 0"):
        normalize_character([np.array([[0.0, 0.0], [1.0, 1.0]])], size=size)


def test_normalize_accepts_numpy_and_int_sizes():
    s = [np.array([[0.0, 0.0], [1.0, 2.0]])]
    ref = normalize_character(s, size=2.0)
    for size in (2, np.float64(2.0), np.int64(2), np.float32(2.0)):
        np.testing.assert_array_equal(normalize_character(s, size=size)[0], ref[0])


def test_normalize_without_aspect_scales_each_axis_to_size():
    strokes = [np.array([[10.0, 20.0], [30.0, 60.0]]), np.array([[20.0, 40.0]])]  # extent 20 x 40
    pts = np.concatenate(normalize_character(strokes, size=3.0, keep_aspect=False))
    np.testing.assert_allclose(np.ptp(pts, axis=0), [3.0, 3.0])
    np.testing.assert_allclose((pts.min(0) + pts.max(0)) / 2, 0.0, atol=1e-12)
    # the closed form per axis: (p - centre) * size / extent
    np.testing.assert_allclose(pts[0], [(10 - 20) * 3 / 20, (20 - 40) * 3 / 40])
    line = normalize_character([np.array([[5.0, 0.0], [5.0, 8.0]])], size=2.0, keep_aspect=False)[0]
    np.testing.assert_allclose(line, [[0.0, -1.0], [0.0, 1.0]])  # no width: only centred on that axis


def test_render_places_ink_by_geometry_top_is_high_y_left_is_low_x():
    """A bar at the top (y = 1, x 0..1) and a dot at the bottom left (0, 0). The centre lines span
    size - 2 margin - width = 22 px = 176 supersampled px: the bar's centre is 88 px above the canvas centre,
    so with a 16 px pen it covers supersampled rows 16-31, output rows 2 and 3; the dot (radius 8 px at
    supersampled row 199.5) touches output rows 23-25, columns 1-3."""
    img = render_image([np.array([[0.0, 1.0], [1.0, 1.0]]), np.array([[0.0, 0.0]])])
    np.testing.assert_allclose(img[2:4, 4:24], 1.0)  # whole pixels under the bar: the box filter gives 1
    assert img[:2, 4:24].sum() == 0 and img[4:23].sum() == 0 and img[26:].sum() == 0  # (round caps touch rows 1, 23)
    assert img[24:26, 2:4].min() > 0.5 and img[23:26, 4:].sum() == 0  # the dot: bottom left only


@pytest.mark.parametrize("call, name", [
    (lambda s: smooth_strokes(s, sigma=None), "sigma"), (lambda s: smooth_strokes(s, sigma="wide"), "sigma"),
    (lambda s: render_image(s, line_width=float("nan")), "line_width"), (lambda s: render_image(s, line_width=None), "line_width"),
    (lambda s: render_image(s, size=28.5), "size"), (lambda s: render_image(s, supersample=True), "supersample"),
    (lambda s: render_image(s, margin=None), "margin"),
])
def test_bad_pipeline_settings_are_value_errors_naming_the_setting(call, name):
    """None, NaN, strings, bools and fractional sizes are ValueErrors that name the setting (None and
    strings had been TypeErrors from numpy)."""
    strokes = [np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]])]
    with pytest.raises(ValueError, match=name):
        call(strokes)
    np.testing.assert_array_equal(render_image(strokes, size=np.int64(28), margin=2.0),
                                  render_image(strokes))  # integral numpy / float settings still pass


def test_letter_path_scale_and_n_are_value_errors():
    from iocgym.envs.letters import letter_path

    for kwargs in ({"scale": None}, {"scale": "big"}, {"scale": -0.1}, {"n": 1}, {"n": 10.5}):
        with pytest.raises(ValueError, match="scale|n must"):
            letter_path("G", **kwargs)
