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
