"""SVRCloner (Fig. 4.12's behaviour-cloning baseline)."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.agents import TrajectoryPredictor, make
from iocgym.agents.baselines.svr import SVRCloner


def _data(rng, n=300):
    A = np.array([[0.9, 0.2], [-0.2, 0.9]])
    X = rng.uniform(-1, 1, (n, 2))
    return X, X @ A.T, A


@pytest.mark.parametrize("target", ["increment", "next"])
def test_svr_learns_a_linear_map_and_rolls_out(target):
    rng = np.random.default_rng(0)
    X, Y, A = _data(rng)
    agent = SVRCloner(target=target, C_grid=(10.0, 100.0), gamma_grid=(0.1, 0.5), epsilon_grid=(0.001,),
                      random_state=0).fit((X, Y))
    Z = rng.uniform(-0.8, 0.8, (50, 2))
    np.testing.assert_allclose(agent.predict_next(Z), Z @ A.T, atol=0.02)
    traj = agent.predict_trajectory(Z[:3], 5)
    exact = [Z[:3]]
    for _ in range(5):
        exact.append(exact[-1] @ A.T)
    assert traj.shape == (3, 6, 2)
    np.testing.assert_allclose(traj, np.stack(exact, axis=1), atol=0.08)
    assert set(agent.best_params_[0]) == {"C", "gamma", "epsilon"}


def test_registry_and_protocol():
    agent = make("svr", quick=True)
    assert isinstance(agent, SVRCloner) and isinstance(agent, TrajectoryPredictor)
    assert agent.max_cv_samples == 400


def test_bad_input():
    rng = np.random.default_rng(1)
    X, Y, _ = _data(rng, n=40)
    with pytest.raises(ValueError):
        SVRCloner(target="delta").fit((X, Y))
    with pytest.raises(ValueError):
        SVRCloner(C_grid=(-1.0,)).fit((X, Y))
    with pytest.raises(ValueError):
        SVRCloner().fit((X, Y[:10]))
    with pytest.raises(ValueError, match="not fitted"):
        SVRCloner().predict_next(X)
    agent = SVRCloner(C_grid=(1.0,), gamma_grid=(1.0,)).fit((X, Y))
    with pytest.raises(ValueError):
        agent.predict_next(np.zeros((2, 3)))
    with pytest.raises(ValueError):
        agent.predict_trajectory(X[:2], 0)


def test_sample_limits_and_start_states_are_validated():
    rng = np.random.default_rng(2)
    X, Y, _ = _data(rng, n=40)
    for name in ("max_cv_samples", "max_fit_samples"):
        for bad in (0, -5, 2.5, True):
            with pytest.raises(ValueError, match=f"{name} must be a positive integer or None"):
                SVRCloner(C_grid=(1.0,), gamma_grid=(1.0,), **{name: bad}).fit((X, Y))
    agent = SVRCloner(C_grid=(1.0,), gamma_grid=(1.0,), max_cv_samples=None, max_fit_samples=None,
                      random_state=0).fit((X, Y))
    with pytest.raises(ValueError, match="not fitted"):
        SVRCloner().predict_trajectory(X[:2], 3)
    with pytest.raises(ValueError, match=r"x0 must have shape \(n, 2\)"):
        agent.predict_trajectory(X[0], 3)
    with pytest.raises(ValueError, match=r"x0 must have shape \(n, 2\)"):
        agent.predict_trajectory(np.zeros((2, 3)), 3)
    assert agent.predict_trajectory(np.zeros((0, 2)), 3).shape == (0, 4, 2)


def test_a_wrong_periods_fails_before_the_search():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 2))
    with pytest.raises(ValueError, match="periods must name one period"):
        SVRCloner(C_grid=(1.0,), gamma_grid=(1.0,), periods=(1.0, None, None)).fit((X, X + 0.1))


def test_cross_validation_keeps_each_demonstration_in_one_fold():
    from sklearn.model_selection import GridSearchCV, GroupKFold
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVR

    from iocgym.agents.protocols import transition_chains
    from iocgym.datasets import Trajectories

    rng = np.random.default_rng(1)
    A = np.array([[0.95, 0.1], [-0.1, 0.95]])
    states = np.zeros((12, 30, 2))
    states[:, 0] = rng.uniform(-1, 1, (12, 2))
    for t in range(29):
        states[:, t + 1] = states[:, t] @ A.T + 0.02 * rng.normal(size=(12, 2))
    X, Y = Trajectories(states=states).transitions()
    truth = np.repeat(np.arange(12), 29)  # the demonstration of every stacked transition
    np.testing.assert_array_equal(transition_chains(X, Y), truth)
    assert len(np.unique(transition_chains(X[rng.permutation(len(X))], Y))) > 12  # shuffled: no runs
    grids = dict(C_grid=(0.1, 1.0, 10.0, 100.0), gamma_grid=(0.3, 3.0), epsilon_grid=(0.001,))
    agent = SVRCloner(max_cv_samples=None, random_state=0, **grids).fit((X, Y))
    grid = {"svr__C": list(grids["C_grid"]), "svr__gamma": list(grids["gamma_grid"]), "svr__epsilon": [0.001]}
    for j in range(2):  # the same choice as a grouped search by the true demonstrations
        search = GridSearchCV(make_pipeline(StandardScaler(), SVR(kernel="rbf")), grid, cv=GroupKFold(3),
                              scoring="neg_mean_squared_error").fit(X, (Y - X)[:, j], groups=truth)
        assert agent.best_params_[j] == {k.split("__")[1]: float(v) for k, v in search.best_params_.items()}
    with pytest.raises(ValueError, match="cv_groups"):
        SVRCloner(cv_groups="trajectories").fit((X, Y))


def test_increments_of_a_wrapped_angle_are_taken_across_the_cut():
    """A constant rotation of +0.2 rad per step: the increment at the cut is +0.2, not -2 pi + 0.2."""
    x = np.mod(np.arange(400) * 0.2 + 0.05, 2 * np.pi)
    X, Y = x[:-1, None], np.mod(x[1:], 2 * np.pi)[:, None]
    agent = SVRCloner(C_grid=(10.0,), gamma_grid=(1.0,), epsilon_grid=(0.001,), periods=(2 * np.pi,),
                      random_state=0).fit((X, Y))
    Z = np.array([[3.0], [6.0], [6.15], [6.25]])
    err = np.angle(np.exp(1j * (agent.predict_next(Z)[:, 0] - (Z[:, 0] + 0.2))))
    assert np.abs(err).max() < 0.02


def test_a_failed_refit_keeps_the_fit_and_the_cv_subsample_is_counted():
    rng = np.random.default_rng(1)
    X, Y, _ = _data(rng, n=40)
    agent = SVRCloner(C_grid=(1.0,), gamma_grid=(1.0,)).fit((X, Y))
    before = agent.predict_next(X[:3])
    with pytest.raises(ValueError, match=r"need at least 6 transitions .* got 2 \(max_cv_samples=2 of 40\)"):
        agent.set_params(max_cv_samples=2).fit((X, Y))
    np.testing.assert_array_equal(agent.predict_next(X[:3]), before)


@pytest.mark.parametrize("target", ["increment", "next"])
def test_final_model_is_sklearns_standardized_rbf_svr_on_all_transitions(target):
    """With a one-point grid the search has no choice; the refit must then be scikit-learn's
    StandardScaler + SVR(C, gamma, epsilon) on every transition (max_fit_samples=None), not only on the
    cross-validation subsample, regressing x_{t+1} - x_t or x_{t+1}. The inputs have very different
    scales, so the standardization matters. (Tolerance: libsvm's own stopping tolerance, 1e-3, lets the
    solution depend on the sample order at the 1e-3 level.)"""
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVR

    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (150, 2)) * [5.0, 0.2]
    Y = X + np.column_stack([np.sin(X[:, 0]), np.cos(8 * X[:, 1]) + 0.2 * X[:, 0]])
    Z = rng.uniform(-0.9, 0.9, (20, 2)) * [5.0, 0.2]
    agent = SVRCloner(target=target, C_grid=(7.0,), gamma_grid=(0.4,), epsilon_grid=(0.003,), max_cv_samples=30,
                      max_fit_samples=None, random_state=0).fit((X, Y))
    T = Y - X if target == "increment" else Y
    ref = np.column_stack([make_pipeline(StandardScaler(), SVR(kernel="rbf", C=7.0, gamma=0.4, epsilon=0.003))
                           .fit(X, T[:, j]).predict(Z) for j in range(2)])
    np.testing.assert_allclose(agent.predict_next(Z), Z + ref if target == "increment" else ref, atol=1e-2)
    assert agent.best_params_ == [{"C": 7.0, "gamma": 0.4, "epsilon": 0.003}] * 2


def test_the_search_minimizes_the_cross_validated_squared_error():
    """Heavy-tailed (Student t, 1.5 dof) process noise, where the squared-error and absolute-error
    criteria choose different (C, epsilon): the choice is scikit-learn's grouped grid search on the mean
    squared error of the increments."""
    from sklearn.model_selection import GridSearchCV, GroupKFold
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVR

    from iocgym.datasets import Trajectories

    rng = np.random.default_rng(5)
    A = np.array([[0.95, 0.1], [-0.1, 0.95]])
    states = np.zeros((12, 30, 2))
    states[:, 0] = rng.uniform(-1, 1, (12, 2))
    for t in range(29):
        states[:, t + 1] = states[:, t] @ A.T + 0.02 * rng.standard_t(1.5, size=(12, 2))
    X, Y = Trajectories(states=states).transitions()
    groups = np.repeat(np.arange(12), 29)
    grids = dict(C_grid=(1.0, 10.0), gamma_grid=(0.3,), epsilon_grid=(0.001, 0.1))
    grid = {"svr__C": [1.0, 10.0], "svr__gamma": [0.3], "svr__epsilon": [0.001, 0.1]}

    def best(scoring, j):
        search = GridSearchCV(make_pipeline(StandardScaler(), SVR(kernel="rbf")), grid, cv=GroupKFold(3),
                              scoring=scoring).fit(X, (Y - X)[:, j], groups=groups)
        return {k.split("__")[1]: float(v) for k, v in search.best_params_.items()}

    mse = [best("neg_mean_squared_error", j) for j in range(2)]
    assert mse != [best("neg_mean_absolute_error", j) for j in range(2)]  # the criterion matters here
    agent = SVRCloner(max_cv_samples=None, random_state=0, **grids).fit((X, Y))
    assert agent.best_params_ == mse
