"""Trajectories <-> Minari / imitation episode layouts (iocgym.datasets.episodes)."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.datasets import Trajectories
from iocgym.datasets.episodes import detect_layout, episodes_from_rollouts, from_episodes, to_episodes


def _traj(n=3, t=6, d=2, m=1, full_actions=False, rng=0):
    r = np.random.default_rng(rng)
    return Trajectories(
        states=r.normal(size=(n, t, d)),
        actions=r.normal(size=(n, t if full_actions else t - 1, m)),
        labels={"mode": np.arange(n) % 2, "writer": np.array([f"w{i}" for i in range(n)])},
        extras={"vel": r.normal(size=(n, t, d)), "scale": r.uniform(size=n)},
        images=r.uniform(size=(n, 4, 4)),
        dt=0.05,
    )


def test_minari_fields_match_the_episode_data_layout():
    t = _traj()
    rewards = -np.arange(3 * 5, dtype=float).reshape(3, 5)
    eps = to_episodes(t, "minari", rewards=rewards, terminal=np.array([True, False, True]))
    assert len(eps) == 3
    for i, ep in enumerate(eps):
        assert ep["id"] == i
        np.testing.assert_array_equal(ep["observations"], t.states[i])
        np.testing.assert_array_equal(ep["actions"], t.actions[i])
        np.testing.assert_array_equal(ep["rewards"], rewards[i])
        assert ep["terminations"].dtype == bool and ep["terminations"].shape == (5,)
        # exactly one of terminated / truncated at the last step, none before
        assert not ep["terminations"][:-1].any() and not ep["truncations"][:-1].any()
        assert ep["terminations"][-1] != ep["truncations"][-1]
        # per-step extras go to infos aligned with the observations
        np.testing.assert_array_equal(ep["infos"]["vel"], t.extras["vel"][i])
        assert ep["infos"]["phase"].shape == (6,)
    assert eps[1]["truncations"][-1] and not eps[1]["terminations"][-1]


def test_imitation_fields_match_trajectory_with_rew():
    t = _traj()
    eps = to_episodes(t, "imitation")
    assert set(eps[0]) == {"obs", "acts", "infos", "terminal", "iocgym"}  # no rews without rewards
    eps = to_episodes(t, "imitation", rewards=np.ones((3, 5)), terminal=False)
    assert eps[0]["rews"].shape == (5,) and eps[0]["terminal"] is False
    assert eps[0]["obs"].shape == (6, 2) and eps[0]["acts"].shape == (5, 1)


@pytest.mark.parametrize("layout", ["minari", "imitation"])
@pytest.mark.parametrize("full_actions", [False, True])
def test_round_trip_is_exact(layout, full_actions):
    t = _traj(full_actions=full_actions)
    rewards = np.random.default_rng(1).normal(size=(3, 5))
    back, extra = from_episodes(to_episodes(t, layout, rewards=rewards))
    np.testing.assert_array_equal(back.states, t.states)
    np.testing.assert_array_equal(back.actions, t.actions)
    np.testing.assert_array_equal(back.phase, t.phase)
    np.testing.assert_array_equal(back.images, t.images)
    np.testing.assert_array_equal(back.extras["vel"], t.extras["vel"])
    np.testing.assert_array_equal(back.extras["scale"], t.extras["scale"])
    np.testing.assert_array_equal(back.labels["mode"], t.labels["mode"])
    np.testing.assert_array_equal(back.labels["writer"], t.labels["writer"])
    assert back.labels["writer"].dtype == t.labels["writer"].dtype  # the string width too
    np.testing.assert_array_equal(extra["rewards"], rewards)
    assert back.dt == t.dt and extra["terminal"].all()


def test_foreign_minari_episodes_without_iocgym_metadata():
    # episodes written by hand as minari would store them (no "iocgym" key)
    r = np.random.default_rng(2)
    eps = [{"id": i, "observations": r.normal(size=(11, 3)), "actions": r.normal(size=(10, 2)),
            "rewards": r.normal(size=10), "terminations": np.r_[np.zeros(9, bool), True],
            "truncations": np.zeros(10, bool), "infos": {}} for i in range(4)]
    traj, extra = from_episodes(eps)
    assert traj.states.shape == (4, 11, 3) and traj.actions.shape == (4, 10, 2)
    np.testing.assert_allclose(traj.phase, np.linspace(0, 1, 11))
    np.testing.assert_array_equal(extra["rewards"][2], eps[2]["rewards"])
    assert traj.labels == {} and traj.dt is None


def test_ragged_episodes_need_horizon_and_resample_linearly():
    r = np.random.default_rng(3)
    obs = [r.normal(size=(k, 2)) for k in (5, 9, 7)]
    eps = episodes_from_rollouts(obs, [r.normal(size=(k - 1, 1)) for k in (5, 9, 7)],
                                 [np.zeros(k - 1) for k in (5, 9, 7)], [True, False, True], layout="imitation")
    assert detect_layout(eps[0]) == "imitation"
    with pytest.raises(ValueError, match="horizon"):
        from_episodes(eps)
    traj, extra = from_episodes(eps, horizon=13)
    assert traj.states.shape == (3, 13, 2) and "rewards" not in extra
    np.testing.assert_array_equal(extra["terminal"], [True, False, True])
    grid = np.linspace(0, 1, 13)
    for i, o in enumerate(obs):
        for j in range(2):  # independent reference: numpy's 1-D interpolation
            np.testing.assert_allclose(traj.states[i, :, j], np.interp(grid, np.linspace(0, 1, len(o)), o[:, j]))


def test_dict_observations_need_obs_key():
    r = np.random.default_rng(4)
    ep = {"obs": {"observation": r.normal(size=(4, 3)), "achieved_goal": r.normal(size=(4, 2))},
          "acts": r.normal(size=(3, 1)), "infos": None, "terminal": True}
    with pytest.raises(ValueError, match="obs_key"):
        from_episodes([ep])
    traj, _ = from_episodes([ep], obs_key="achieved_goal")
    np.testing.assert_array_equal(traj.states[0], ep["obs"]["achieved_goal"])


def test_state_only_trajectories_get_empty_actions():
    t = Trajectories(states=np.zeros((2, 4, 2)))
    eps = to_episodes(t, "minari")
    assert eps[0]["actions"].shape == (3, 0) and np.all(eps[0]["rewards"] == 0)
    back, _ = from_episodes(eps)
    assert back.actions is None


def test_bad_input_is_rejected():
    t = _traj()
    with pytest.raises(ValueError, match="layout"):
        to_episodes(t, "d4rl")
    with pytest.raises(ValueError, match="rewards must have shape"):
        to_episodes(t, rewards=np.zeros((3, 6)))
    with pytest.raises(ValueError, match="NaN"):
        to_episodes(t, rewards=np.full((3, 5), np.nan))
    with pytest.raises(ValueError, match="terminal"):
        to_episodes(t, terminal=np.ones(2, bool))
    with pytest.raises(ValueError, match="actions"):
        from_episodes([{"observations": np.zeros((4, 2)), "actions": np.zeros((4, 1))}])
    with pytest.raises(ValueError, match="no episodes"):
        from_episodes([])
    with pytest.raises(ValueError, match="layout"):
        from_episodes([{"states": np.zeros((3, 2))}])


@pytest.mark.parametrize("horizon", [2.5, "x", 1, True])
def test_horizon_must_be_an_integer_of_at_least_two(horizon):
    with pytest.raises(ValueError, match="horizon must be an integer >= 2"):
        from_episodes(to_episodes(_traj()), horizon=horizon)


def test_episodes_whose_iocgym_entries_disagree_are_a_clear_error():
    episodes = to_episodes(_traj())
    del episodes[1]["iocgym"]["labels"]["writer"]
    with pytest.raises(ValueError, match="episode 1's 'iocgym' entry disagrees"):
        from_episodes(episodes)


def test_resampling_keeps_the_per_demonstration_data():
    t = _traj()
    back, _ = from_episodes(to_episodes(t, "minari"), horizon=11)
    assert back.states.shape == (3, 11, 2) and back.dt is None  # a new step
    np.testing.assert_array_equal(back.labels["writer"], t.labels["writer"])
    np.testing.assert_array_equal(back.images, t.images)
    np.testing.assert_array_equal(back.extras["scale"], t.extras["scale"])
    assert "vel" not in back.extras  # per-step: not on the new grid


def test_a_two_state_episode_resamples_its_single_action():
    r = np.random.default_rng(4)
    obs = [r.normal(size=(2, 2)), r.normal(size=(3, 2))]
    acts = [np.array([[0.5]]), np.array([[1.0], [3.0]])]
    eps = episodes_from_rollouts(obs, acts, [np.zeros(1), np.zeros(2)], [True, True], layout="imitation")
    traj, _ = from_episodes(eps, horizon=4)
    np.testing.assert_allclose(traj.actions[0, :, 0], 0.5)  # held: one action has nothing to interpolate
    np.testing.assert_allclose(traj.actions[1, :, 0], np.interp(np.linspace(0, 1, 3), [0, 1], [1.0, 3.0]))


def test_the_wrong_layout_is_a_clear_error():
    eps = to_episodes(_traj(), "imitation")
    with pytest.raises(ValueError, match="a 'minari' episode needs 'observations'.*other layout"):
        from_episodes(eps, layout="minari")


def test_episodes_of_two_calls_keep_every_label_whole():
    a = _traj(n=2)
    b = _traj(n=2, rng=1)
    a.labels["writer"] = np.array(["w1", "w2"])
    b.labels["writer"] = np.array(["w10", "w11"])
    b.labels["mode"] = np.array([0.5, 1.5])
    back, _ = from_episodes(to_episodes(a, "minari") + to_episodes(b, "minari"))
    assert back.labels["writer"].tolist() == ["w1", "w2", "w10", "w11"]
    assert back.labels["mode"].tolist() == [0.0, 1.0, 0.5, 1.5]


def test_rollouts_mark_termination_or_truncation_at_the_last_step_only():
    """Minari's convention: a terminated episode has terminations[-1], a truncated one truncations[-1]."""
    r = np.random.default_rng(5)
    obs = [r.normal(size=(4, 2)), r.normal(size=(3, 2))]
    eps = episodes_from_rollouts(obs, [np.zeros((3, 1)), np.zeros((2, 1))], [np.ones(3), np.ones(2)], [True, False])
    assert eps[0]["terminations"].tolist() == [False, False, True] and not eps[0]["truncations"].any()
    assert eps[1]["truncations"].tolist() == [False, True] and not eps[1]["terminations"].any()
    _, extra = from_episodes(eps, horizon=5)
    assert extra["terminal"].tolist() == [True, False]
    imitation = episodes_from_rollouts(obs, [np.zeros((3, 1)), np.zeros((2, 1))], [np.ones(3), np.ones(2)],
                                       [True, False], layout="imitation")
    assert [ep["terminal"] for ep in imitation] == [True, False]
