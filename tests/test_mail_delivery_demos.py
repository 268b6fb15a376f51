"""Tests of the mail delivery layouts and demonstrator (iocgym.datasets.mail_delivery, 4.7.3.2)."""

import numpy as np
import pytest

from iocgym.datasets import mail_delivery as md


def test_minimum_jerk_law():
    tau = np.linspace(0, 1, 2001)
    s, ds = md.minimum_jerk(tau)
    assert s[0] == 0 and s[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(np.gradient(s, tau)[5:-5], ds[5:-5], atol=1e-4)  # finite differences
    assert ds[0] == 0 and ds[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.argmax(ds) == 1000  # bell-shaped, peak at mid-time (15/8 of the mean speed)
    assert ds.max() == pytest.approx(15 / 8)


def test_layouts_in_ranges_and_separated():
    rng = np.random.default_rng(0)
    for _ in range(300):
        L = md.sample_layout(rng)
        for i, name in enumerate(md.OBJECTS):
            (x0, x1), (y0, y1) = md.REGIONS[name]
            assert x0 <= L.positions[i, 0] <= x1 and y0 <= L.positions[i, 1] <= y1
        assert np.all(np.abs(L.yaw) <= md.YAW_RANGE)
        for group in ((0, 1, 2), (3, 4, 5)):
            p = L.positions[list(group), :2]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(3, 1)]
            assert d.min() >= md.MIN_SEPARATION
        F = L.frames()
        np.testing.assert_allclose(np.einsum("mji,mjk->mik", F[:, :3, :3], F[:, :3, :3]), np.broadcast_to(np.eye(3), (6, 3, 3)), atol=1e-12)


def test_demonstrations_follow_their_mode():
    rng = np.random.default_rng(1)
    for k in range(150):
        mode = k % 3
        L = md.sample_layout(rng)
        d = md.demonstrate(L, mode, rng)
        visited = md.visited_areas(d.pos - [0, 0, md.MAIL_THICKNESS], d.grasp, L)
        want = np.zeros(2, bool)
        want[md.MODE_VIA[mode] - 1] = True
        assert np.array_equal(visited, want)
        np.testing.assert_allclose(d.pos[0], md.HOME_EE)
        # the grasp happens at the mail, the release over the opening of the mode's box
        i_on = np.argmax(d.grasp)
        i_off = len(d.grasp) - np.argmax(d.grasp[::-1])
        np.testing.assert_allclose(d.pos[i_on], L.positions[0] + [0, 0, md.MAIL_THICKNESS], atol=1e-9)
        box = L.positions[md.MODE_BOX[mode]]
        assert np.linalg.norm(d.pos[i_off][:2] - box[:2]) < 0.015
        assert d.pos[:, 2].min() >= md.TABLE_Z + md.MAIL_THICKNESS - 1e-9  # never below the table
        # the hand rests (minimum-jerk end points) at the grasp and at the release
        v = np.linalg.norm(np.diff(d.pos, axis=0), axis=1) / 0.02
        assert v[i_on - 1] < 1e-9 and v[-1] < 1e-9 and v.max() < 1.5  # human-like speeds (m/s)


def test_default_set_is_four_per_mode():
    tr = md.mail_delivery_demonstrations()
    assert tr.states.shape == (12, 200, 3) and tr.frames.shape == (12, 6, 4, 4)
    assert np.bincount(tr.labels["mode"]).tolist() == [4, 4, 4]
    assert len({tuple(np.round(l[:, :2].ravel(), 6)) for l in tr.extras["layout"]}) == 12  # a new layout each
    ev = tr.extras["events"]
    assert np.all((0 < ev[:, 0]) & (ev[:, 0] < ev[:, 1]) & (ev[:, 1] < ev[:, 2]) & (ev[:, 2] < 1))
    again = md.mail_delivery_demonstrations()
    np.testing.assert_array_equal(tr.states, again.states)


def test_layout_options_and_errors():
    L = md.layout_from_options({"box1": [0.6, -0.1, 0.3]}, rng=0)
    np.testing.assert_allclose(L.positions[4], [0.6, -0.1, md.TABLE_Z + md.BOX_SIZE[2]])
    assert L.yaw[4] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="unknown layout"):
        md.layout_from_options({"box9": [0, 0]})
    with pytest.raises(ValueError, match="mode"):
        md.demonstrate(L, 3)
    with pytest.raises(ValueError, match="n_per_mode"):
        md.mail_delivery_demonstrations(n_per_mode=0)
    for bad, match in (({"n_per_mode": float("nan")}, "n_per_mode must be an integer >= 1"),
                       ({"n_per_mode": None}, "n_per_mode must be an integer >= 1"),
                       ({"horizon": float("inf")}, "horizon must be an integer >= 2"),
                       ({"modes": (True,)}, "modes must be a non-empty subset of")):
        with pytest.raises(ValueError, match=match):
            md.mail_delivery_demonstrations(**bad)


@pytest.mark.parametrize("mode", [1.0, np.float64(2.0), "1", None])
def test_demonstrate_mode_must_be_an_integer(mode):
    with pytest.raises(ValueError, match="mode must be the integer 0, 1 or 2"):
        md.demonstrate(md.sample_layout(0), mode, 0)


def test_demonstrate_accepts_numpy_integer_modes():
    L = md.sample_layout(0)
    a, b = md.demonstrate(L, 1, 0), md.demonstrate(L, np.int64(1), 0)
    np.testing.assert_array_equal(a.pos, b.pos)


@pytest.mark.parametrize("shape", [(3, 4), (6, 2), (12,), (2, 2, 3)])
def test_visited_areas_needs_n_by_3_positions(shape):
    with pytest.raises(ValueError, match=r"mail_positions must have shape \(n, 3\)"):
        md.visited_areas(np.zeros(shape), np.ones(4, bool), md.sample_layout(0))


def test_demonstration_set_is_each_demo_resampled_on_its_own_phase():
    """Every row is one demonstration (drawn in the documented order: a layout, then the demo, from one
    generator) sampled at phase * duration with numpy's linear interpolation; the grasp flag is the nearest
    sample's; the frames, layout and events are those of that demo."""
    tr = md.mail_delivery_demonstrations(n_per_mode=1, seed=3, horizon=57)
    rng = np.random.default_rng(3)
    phase = np.linspace(0.0, 1.0, 57)
    np.testing.assert_array_equal(tr.phase, phase)
    for i, mode in enumerate((0, 1, 2)):
        layout = md.sample_layout(rng)
        demo = md.demonstrate(layout, mode, rng)
        tq = phase * demo.t[-1]
        want = np.column_stack([np.interp(tq, demo.t, demo.pos[:, k]) for k in range(3)])
        np.testing.assert_allclose(tr.states[i], want, atol=1e-15)
        nearest = np.clip(np.rint(tq / 0.02).astype(int), 0, len(demo.t) - 1)
        np.testing.assert_array_equal(tr.extras["grasp"][i], demo.grasp[nearest])
        assert tr.labels["mode"][i] == mode and tr.extras["duration"][i] == demo.t[-1]
        np.testing.assert_allclose(tr.extras["events"][i],
                                   [demo.events[k] / demo.t[-1] for k in ("grasp", "lift", "release")])
        # closed forms: the start is HOME_EE, the end the release point over the mode's box
        np.testing.assert_allclose(tr.states[i, 0], md.HOME_EE, atol=1e-12)
        box = layout.positions[md.MODE_BOX[mode]]
        np.testing.assert_allclose(tr.states[i, -1], box + [0.0, 0.0, md.RELEASE_HEIGHT], atol=1e-9)
        # extras["layout"] is (x, y, yaw) per object, and each frame is the yaw rotation about z at that point
        lay = tr.extras["layout"][i]
        np.testing.assert_allclose(lay[:, :2], layout.positions[:, :2])
        F = tr.frames[i]
        np.testing.assert_allclose(F[:, :2, 3], lay[:, :2], atol=1e-12)
        np.testing.assert_allclose(F[:, 0, 0], np.cos(lay[:, 2]), atol=1e-12)
        np.testing.assert_allclose(F[:, 1, 0], np.sin(lay[:, 2]), atol=1e-12)


def test_demonstration_at_interpolates_between_samples():
    d = md.demonstrate(md.sample_layout(0), 0, 0)
    k = int(np.argmax(np.linalg.norm(np.diff(d.pos, axis=0), axis=1)))  # where the hand moves fastest
    pos, grasp = d.at(0.5 * (d.t[k] + d.t[k + 1]))
    np.testing.assert_allclose(pos, 0.5 * (d.pos[k] + d.pos[k + 1]), atol=1e-15)
    assert grasp == bool(d.grasp[k])
    i_on = int(np.argmax(d.grasp))
    assert d.at(d.t[i_on])[1] and not d.at(d.t[i_on] - 1e-6)[1]  # the command of the sample at or before
