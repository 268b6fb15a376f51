import numpy as np
import pytest

from iocgym.datasets import Character, Trajectories, resample_curve


def _circle(n_demo=3, t=50):
    phase = np.linspace(0, 1, t)
    radius = 1.0 + 0.1 * np.arange(n_demo)[:, None]
    states = np.stack([radius * np.cos(np.pi * phase), radius * np.sin(np.pi * phase)], axis=-1)
    return Trajectories(states=states, labels={"id": np.arange(n_demo)}), radius


def test_shapes_and_transitions():
    traj, _ = _circle()
    assert (traj.n, traj.horizon, traj.dim) == (3, 50, 2)
    X, Y = traj.transitions()
    assert X.shape == Y.shape == (3 * 49, 2)
    np.testing.assert_array_equal(X[49], traj.states[1, 0])
    np.testing.assert_array_equal(Y[48], traj.states[0, 49])


def test_resample_by_phase_matches_the_underlying_curve():
    traj, radius = _circle(t=40)
    fine = traj.resample(200)
    phase = np.linspace(0, 1, 200)
    truth = np.stack([radius * np.cos(np.pi * phase), radius * np.sin(np.pi * phase)], axis=-1)
    assert np.abs(fine.states - truth).max() < 1e-4
    np.testing.assert_array_equal(fine.labels["id"], [0, 1, 2])


def test_resample_by_arclength_is_equally_spaced():
    pts = np.column_stack([np.linspace(0, 1, 30) ** 2, np.zeros(30)])  # uneven spacing on a line
    out = resample_curve(pts, 11)
    np.testing.assert_allclose(out[:, 0], np.linspace(0, 1, 11), atol=1e-9)


def test_split_is_seeded_and_disjoint():
    traj, _ = _circle(n_demo=10)
    a_train, a_test = traj.split(7, rng=3)
    b_train, _ = traj.split(7, rng=3)
    np.testing.assert_array_equal(a_train.labels["id"], b_train.labels["id"])
    assert set(a_train.labels["id"]).isdisjoint(a_test.labels["id"])
    assert len(a_train) == 7 and len(a_test) == 3
    with pytest.raises(ValueError, match="between 1 and 9"):
        traj.split(10)


def test_save_load_round_trip(tmp_path):
    traj, _ = _circle()
    traj.actions = None
    full = Trajectories(states=traj.states, images=np.random.default_rng(0).random((3, 28, 28)),
                        labels={"char": np.array(["a", "b", "c"])}, extras={"vel": traj.states * 2}, dt=0.01)
    path = full.save(tmp_path / "demo.npz")
    back = Trajectories.load(path)
    np.testing.assert_array_equal(back.states, full.states)
    np.testing.assert_array_equal(back.images, full.images)
    np.testing.assert_array_equal(back.labels["char"], ["a", "b", "c"])
    np.testing.assert_array_equal(back.extras["vel"], full.extras["vel"])
    assert back.dt == 0.01
    assert not list(tmp_path.glob(".*tmp*"))


def test_load_corrupt_file_names_it(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        Trajectories.load(bad)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(states=np.zeros((4, 2))), r"shape \(N, T, d\)"),
        (dict(states=np.full((2, 3, 2), np.nan)), "NaN or infinite"),
        (dict(states=np.zeros((2, 3, 2)), phase=np.array([0, 0.7, 0.5])), "non-decreasing"),
        (dict(states=np.zeros((2, 3, 2)), labels={"mode": np.arange(3)}), "leading dimension 2"),
        (dict(states=np.zeros((2, 3, 2)), actions=np.zeros((2, 5, 1))), "actions must have shape"),
    ],
)
def test_bad_input_is_a_clear_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Trajectories(**kwargs)


def test_character_rejects_bad_strokes():
    with pytest.raises(ValueError, match="no strokes"):
        Character("a", "w01", 1, [])
    with pytest.raises(ValueError, match="NaN"):
        Character("a", "w01", 1, [np.array([[0.0, np.inf]])])


def test_resample_keeps_per_demonstration_extras_and_drops_per_step_ones():
    traj, _ = _circle(n_demo=3, t=20)
    traj = Trajectories(states=traj.states, labels=traj.labels, dt=0.1,
                        extras={"speed": np.array([1.0, 2.0, 3.0]), "goal": np.arange(6.0).reshape(3, 2),
                                "layout": np.ones((3, 4, 2)), "vel": traj.states * 2, "t": np.ones((3, 20))})
    for by in ("phase", "arclength"):
        out = traj.resample(30, by=by)
        assert sorted(out.extras) == ["goal", "layout", "speed"]
        for key in ("speed", "goal", "layout"):
            np.testing.assert_array_equal(out.extras[key], traj.extras[key])
            assert out.extras[key].dtype == traj.extras[key].dtype
        np.testing.assert_array_equal(out.labels["id"], [0, 1, 2])
        assert out.actions is None


def test_resample_states_are_unchanged_by_the_extras_fix():
    traj, _ = _circle(n_demo=2, t=25)
    with_extras = Trajectories(states=traj.states, extras={"k": np.array([4, 5]), "v": traj.states.copy()})
    np.testing.assert_array_equal(with_extras.resample(40).states, traj.resample(40).states)


def test_resample_lasa_keeps_its_non_per_step_extras():
    from iocgym.datasets import load_lasa

    g = load_lasa("G")
    out = g.resample(100)
    assert sorted(out.extras) == ["dt"]  # vel, acc and t are per step (7, 1000, ...)
    np.testing.assert_array_equal(out.extras["dt"], g.extras["dt"])
    np.testing.assert_array_equal(out.labels["shape"], g.labels["shape"])
    assert out.states.shape == (7, 100, 2)


@pytest.mark.parametrize(
    "phase, message",
    [
        (np.linspace(0.2, 0.8, 5), r"must span \[0, 1\]"),
        (np.linspace(0.0, 0.5, 5), r"must span \[0, 1\]"),
        (np.linspace(0.5, 1.0, 5), r"must span \[0, 1\]"),
        (np.zeros(5), "two distinct phase values"),
        (np.full(5, 0.5), "two distinct phase values"),
    ],
)
def test_resample_by_phase_refuses_to_extrapolate(phase, message):
    traj = Trajectories(np.random.default_rng(0).normal(size=(3, 5, 2)), phase=phase)
    with pytest.raises(ValueError, match=message):
        traj.resample(9)
    assert traj.resample(9, by="arclength").horizon == 9  # the phase plays no part there


def test_resample_single_step_and_horizon_type():
    one = Trajectories(np.zeros((2, 1, 2)))
    with pytest.raises(ValueError, match="two distinct phase values"):
        one.resample(5)
    traj, _ = _circle()
    for bad in (10.0, None, "10", True):
        with pytest.raises(ValueError, match="horizon must be an integer"):
            traj.resample(bad)
    with pytest.raises(ValueError, match="horizon must be an integer >= 2, got 1"):
        traj.resample(1)
    assert traj.resample(np.int64(7)).horizon == 7


def test_save_appends_npz_like_numpy(tmp_path):
    traj, _ = _circle()
    other = tmp_path / "tr.npz"
    other.write_bytes(b"someone else's file")
    path = traj.save(tmp_path / "tr.v1")
    assert path == tmp_path / "tr.v1.npz" and path.is_file()
    assert other.read_bytes() == b"someone else's file"
    np.testing.assert_array_equal(Trajectories.load(tmp_path / "tr.v1").states, traj.states)
    np.testing.assert_array_equal(Trajectories.load(path).states, traj.states)
    assert traj.save(tmp_path / "plain") == tmp_path / "plain.npz"
    np.testing.assert_array_equal(Trajectories.load(tmp_path / "plain").states, traj.states)
    with pytest.raises(FileNotFoundError):
        Trajectories.load(tmp_path / "missing")


def test_save_refuses_object_arrays_before_writing(tmp_path):
    traj, _ = _circle()
    bad = Trajectories(traj.states, labels={"o": np.array([1, "a", None], dtype=object)})
    with pytest.raises(ValueError, match=r"labels\['o'\] is an object array"):
        bad.save(tmp_path / "obj.npz")
    bad = Trajectories(traj.states, extras={"o": np.array([{}, {}, {}], dtype=object)})
    with pytest.raises(ValueError, match=r"extras\['o'\] is an object array"):
        bad.save(tmp_path / "obj.npz")
    assert not list(tmp_path.iterdir())
    ok = Trajectories(traj.states, labels={"c": np.array(["a", "bb", "c"])})
    np.testing.assert_array_equal(Trajectories.load(ok.save(tmp_path / "ok.npz")).labels["c"], ["a", "bb", "c"])


def test_constructor_and_helpers_give_clear_errors():
    states = np.zeros((3, 4, 2))
    with pytest.raises(ValueError, match="states is required"):
        Trajectories(None)
    with pytest.raises(ValueError, match="dt must be a positive finite number"):
        Trajectories(states, dt="0.1")
    assert Trajectories(states, dt=np.float32(0.5)).dt == np.float32(0.5)
    with pytest.raises(ValueError, match="at least one point"):
        resample_curve(np.zeros((0, 2)), 5)
    with pytest.raises(ValueError, match="n must be an integer"):
        resample_curve(np.zeros((3, 2)), 2.5)
    with pytest.raises(ValueError, match="n must be an integer"):
        resample_curve(np.zeros((3, 2)), 10.0)
    traj, _ = _circle(n_demo=4)
    with pytest.raises(ValueError, match=r"boolean mask must have shape \(4,\)"):
        traj.subset(np.array([True, False]))
    np.testing.assert_array_equal(traj.subset(np.array([True, False, True, False])).labels["id"], [0, 2])
    np.testing.assert_array_equal(traj.subset([3, 1]).labels["id"], [3, 1])
    np.testing.assert_array_equal(traj.subset(slice(1, 3)).labels["id"], [1, 2])


def test_split_needs_a_count_or_a_fraction():
    tr = Trajectories(np.zeros((4, 3, 2)))
    for bad in (None, "2", True):
        with pytest.raises(ValueError, match="n_train must be a number of demonstrations or a fraction"):
            tr.split(bad)


def test_the_callers_arrays_are_copied_and_resampled_sets_share_nothing():
    rng = np.random.default_rng(0)
    states, images, mode = rng.normal(size=(3, 5, 2)), rng.uniform(size=(3, 4, 4)), np.arange(3)
    traj = Trajectories(states=states, images=images, labels={"mode": mode})
    states[0, 0, 0] = images[0, 0, 0] = mode[0] = 99
    assert traj.states[0, 0, 0] != 99 and traj.images[0, 0, 0] != 99 and traj.labels["mode"][0] == 0
    resampled = traj.resample(9)
    resampled.images[1] += 1.0
    resampled.labels["mode"][1] = 7
    assert not np.shares_memory(resampled.images, traj.images) and traj.labels["mode"][1] == 1


@pytest.mark.parametrize("dt", [True, np.array([0.1, 0.2]), "0.1"])
def test_dt_must_be_one_number(dt):
    with pytest.raises(ValueError, match="dt must be a positive finite number"):
        Trajectories(states=np.zeros((2, 3, 1)), dt=dt)


def test_numpy_float_fractions_split_and_out_of_range_indices_are_value_errors():
    traj = Trajectories(states=np.zeros((5, 3, 1)), dt=np.float32(0.5))
    assert traj.dt == 0.5 and type(traj.dt) is float
    train, test = traj.split(np.float32(0.6), rng=0)
    assert (len(train), len(test)) == (3, 2)
    with pytest.raises(ValueError, match="index out of range for 5 demonstrations"):
        traj.subset([7])


def test_resample_keeps_total_duration():
    rng = np.random.default_rng(0)
    tr = Trajectories(states=rng.normal(size=(3, 11, 2)), dt=0.01)
    out = tr.resample(21)
    assert out.dt * (out.horizon - 1) == pytest.approx(tr.dt * (tr.horizon - 1))
    assert out.dt == pytest.approx(0.005)


def test_fractional_split_rounds_to_nearest():
    tr = Trajectories(states=np.zeros((10, 5, 2)))
    a, b = tr.split(0.79, rng=0)
    assert (a.n, b.n) == (8, 2)


# ------------------------------------------------------------------ independent truth: closed forms


def test_resample_by_phase_follows_a_non_uniform_phase_exactly_for_a_cubic():
    """A cubic spline reproduces a cubic polynomial exactly, so on an uneven phase grid the resampled
    states are the polynomial at the new, uniform phase (a resampler that ignores the phase is not)."""
    phase = np.linspace(0.0, 1.0, 30) ** 2
    f = lambda p: np.stack([p**3 - 2.0 * p, 0.5 * p**2 + 1.0], axis=-1)  # noqa: E731
    traj = Trajectories(states=np.stack([f(phase), 2.0 * f(phase)]), phase=phase)
    out = traj.resample(17)
    grid = np.linspace(0.0, 1.0, 17)
    np.testing.assert_array_equal(out.phase, grid)
    np.testing.assert_allclose(out.states, np.stack([f(grid), 2.0 * f(grid)]), atol=1e-12)


def test_resample_curve_is_equally_spaced_in_euclidean_arc_length():
    # three points (the linear branch): a 3-4-5 diagonal then 5 to the right; half the length is the corner
    np.testing.assert_allclose(resample_curve(np.array([[0.0, 0.0], [3.0, 4.0], [8.0, 4.0]]), 3),
                               [[0, 0], [3, 4], [8, 4]], atol=1e-12)
    np.testing.assert_allclose(resample_curve(np.array([[0.0, 0.0], [3.0, 4.0], [8.0, 4.0]]), 5)[1], [1.5, 2.0], atol=1e-12)
    # a quarter of the unit circle sampled unevenly (the spline branch): the new points lie on the circle
    # (a polyline's chords sag by 1.5e-3 here) at equally spaced angles (arc length = angle)
    th = 0.5 * np.pi * (np.arange(21) / 20) ** 1.5
    out = resample_curve(np.column_stack([np.cos(th), np.sin(th)]), 11)
    assert np.abs(np.linalg.norm(out, axis=1) - 1.0).max() < 1e-4
    np.testing.assert_allclose(np.arctan2(out[:, 1], out[:, 0]), np.linspace(0.0, 0.5 * np.pi, 11), atol=1e-3)


def test_save_load_round_trip_keeps_every_field_exactly(tmp_path):
    rng = np.random.default_rng(7)
    phase = np.linspace(0.0, 1.0, 6) ** 1.7
    full = Trajectories(states=rng.normal(size=(2, 6, 3)), phase=phase, actions=rng.normal(size=(2, 5, 1)),
                        frames=np.broadcast_to(np.eye(4), (2, 3, 4, 4)) + 0.01 * rng.normal(size=(2, 3, 4, 4)),
                        labels={"mode": np.array([2, 0])}, extras={"scale": np.array([0.5, 1.5])}, dt=0.0123456789)
    back = Trajectories.load(full.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(back.phase, phase)
    np.testing.assert_array_equal(back.actions, full.actions)
    np.testing.assert_array_equal(back.frames, full.frames)
    np.testing.assert_array_equal(back.labels["mode"], [2, 0])
    np.testing.assert_array_equal(back.extras["scale"], [0.5, 1.5])
    assert back.dt == 0.0123456789 and back.images is None


def test_split_without_shuffle_keeps_the_order():
    traj, _ = _circle(n_demo=5)
    train, test = traj.split(3, shuffle=False)
    np.testing.assert_array_equal(train.labels["id"], [0, 1, 2])
    np.testing.assert_array_equal(test.labels["id"], [3, 4])
    train, test = traj.split(3, rng=0)
    assert sorted(np.r_[train.labels["id"], test.labels["id"]].tolist()) == [0, 1, 2, 3, 4]  # a partition
