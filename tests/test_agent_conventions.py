"""scikit-learn estimator conventions of every agent: hyperparameters stored unchanged by the
constructor, ``get_params`` / ``set_params`` from the ``__init__`` signature (so
``sklearn.base.clone`` works), validation where the parameters are used, learned state that
neither aliases the caller's objects nor survives a failed refit, "not fitted" errors that
``hasattr`` understands, and fits that leave the global random generators alone."""

from __future__ import annotations

import random
import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from iocgym.agents import PassiveDynamics, agent_specs, make
from iocgym.agents._params import ParamsMixin
from iocgym.agents.mode_filter import ModeFilter

warnings.filterwarnings("ignore", category=UserWarning)

_REF = np.stack([np.linspace(0.0, 0.1, 11), 0.05 * np.sin(np.linspace(0.0, 1.0, 11))], axis=1)
_K = np.broadcast_to(300.0 * np.eye(2), (11, 2, 2)).copy()
#: the required constructor arguments of the registered agents that have some
_REQUIRED = {"impedance-learned": {"reference": _REF, "stiffness": _K},
             "constant-low": {"reference": _REF}, "constant-high": {"reference": _REF}}


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if hasattr(a, "get_params") and not isinstance(a, type):
        return type(a) is type(b) and _same(a.get_params(deep=False), b.get_params(deep=False))
    return a == b


def _registered() -> list[str]:
    return [s.name for s in agent_specs() if s.source == "iocgym"]


def _agent(name: str):
    return make(name, quick=True, **_REQUIRED.get(name, {}))


# ----------------------------------------------------------------------------- every agent
@pytest.mark.parametrize("name", _registered())
def test_clone_round_trips_the_parameters(name):
    agent = _agent(name)
    params = agent.get_params(deep=False)
    assert list(params) == list(type(agent)._get_param_names())
    twin = clone(agent)
    assert type(twin) is type(agent) and twin is not agent
    assert _same(twin.get_params(deep=False), params)
    assert _same(type(agent)(**params).get_params(deep=False), params)  # the constructor stores them unchanged


@pytest.mark.parametrize("name", _registered())
def test_set_params_is_reflected_by_get_params(name):
    agent = _agent(name)
    before = agent.get_params(deep=False)
    marker = {k: object() for k in before}
    assert agent.set_params(**marker) is agent  # no validation at set time (scikit-learn convention)
    assert all(agent.get_params(deep=False)[k] is v for k, v in marker.items())
    agent.set_params(**before)
    assert _same(agent.get_params(deep=False), before)
    with pytest.raises(ValueError, match="unknown parameter 'bogus'; allowed: "):
        agent.set_params(bogus=1)
    with pytest.raises(ValueError, match="unknown parameter"):  # refused as a whole: nothing set
        agent.set_params(**{next(iter(before)): marker[next(iter(before))]}, bogus=1)
    assert _same(agent.get_params(deep=False), before)


def test_params_mixin_refuses_var_keyword_constructors_and_handles_nested_estimators():
    class Loose(ParamsMixin):
        def __init__(self, a=1, **kwargs):
            self.a = a

    with pytest.raises(TypeError, match=r"Loose.__init__ takes \*\*kwargs"):
        Loose().get_params()

    class Inner(ParamsMixin):
        def __init__(self, b=2):
            self.b = b

    class Outer(ParamsMixin):
        def __init__(self, inner=None, c=3):
            self.inner = inner
            self.c = c

    o = Outer(Inner())
    assert o.get_params() == {"inner__b": 2, "inner": o.inner, "c": 3}
    assert o.get_params(deep=False) == {"inner": o.inner, "c": 3}
    o.set_params(inner__b=5, c=4)
    assert o.inner.b == 5 and o.c == 4
    with pytest.raises(ValueError, match="'c' is not an estimator"):
        o.set_params(c__x=1)


def test_unregistered_estimators_clone():
    from iocgym.agents.baselines.features import QuadraticFeatures, RBFFeatures
    from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer
    from iocgym.agents.lognormal_handwriting import LognormalTrajectoryEnsemble
    from iocgym.agents.style_adaptation import TrajectoryStyleEnsemble
    from iocgym.agents.trajectory_clustering import KMeansClustering

    for est in (LognormalTrajectoryEnsemble(n_estimators=3), TrajectoryStyleEnsemble(n_estimators=2),
                KMeansClustering(n_init=5), CEMTrajectoryOptimizer(n_iter=3), RBFFeatures(n_per_dim=(3, 4)),
                QuadraticFeatures(center=np.array([np.pi, 0.0]))):
        assert _same(clone(est).get_params(deep=False), est.get_params(deep=False))


def test_assoc_vae_ensemble_has_set_params():
    from iocgym.agents.assoc_vae import AssocVAE, AssocVAEEnsemble

    ens = AssocVAEEnsemble(AssocVAE(latent_dim=3), n_members=2)
    assert ens.set_params(n_members=3, estimator__latent_dim=5) is ens
    assert ens.n_members == 3 and ens.estimator.latent_dim == 5 and ens.get_params()["estimator__latent_dim"] == 5
    twin = clone(ens)
    assert twin.estimator is not ens.estimator and twin.estimator.latent_dim == 5 and twin.n_members == 3


# ----------------------------------------------------------------------------- mode filter
def test_mode_filter_constructor_only_stores_and_validates_at_use():
    f = ModeFilter("bogus", n_modes=2, evidence_scale=-1.0)  # no error until used
    assert f.transition == "bogus" and not [k for k in vars(f) if k.endswith("_")]
    with pytest.raises(ValueError, match="transition must be 'uniform'"):
        f.reset()
    f.set_params(transition="uniform")
    with pytest.raises(ValueError, match="evidence_scale must be positive"):
        f.update([0.0, 1.0])


def test_mode_filter_uses_a_transition_replaced_after_construction():
    T = np.array([[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]])
    f = ModeFilter(T, initial_belief=[0.0, 1.0, 0.0])
    f.update(np.zeros(3))
    np.testing.assert_array_equal(f.transition_, T)
    f.transition, f.n_modes = "identity", 3  # what set_params does
    f.reset()
    np.testing.assert_array_equal(f.transition_, np.eye(3))
    f.update([0.0, 50.0, 0.0])  # strong evidence against the current mode: identity T never switches
    assert f.mode_ == 1
    f.set_params(transition="uniform")  # picked up by the next update without a reset
    np.testing.assert_allclose(f.update([0.0, 50.0, 50.0]), [1.0, 0.0, 0.0], atol=1e-15)
    f.set_params(transition=T)
    np.testing.assert_array_equal(f.reset().transition_, T)


def test_mode_filter_update_revalidates_a_replaced_evidence_scale():
    f = ModeFilter(n_modes=3)
    f.update(np.zeros(3))
    f.evidence_scale = -5.0  # accepted silently by update before
    with pytest.raises(ValueError, match="evidence_scale must be positive"):
        f.update(np.zeros(3))
    f.evidence_scale = 1.0
    f.update(np.zeros(3))
    f.set_params(evidence_scale=-5.0)
    with pytest.raises(ValueError, match="evidence_scale must be positive"):
        f.update(np.zeros(3))


def test_mode_filter_soft_counting_refit_is_reproducible():
    rng = np.random.default_rng(0)
    seqs = [rng.normal(0, 1, (15, 3)) + np.array([0, 1, 2]) * (t % 2) for t in range(4)]
    other = [rng.normal(0, 1, (15, 3)) for _ in range(4)]
    for kw in ({}, {"transition": np.full((3, 3), 1 / 3) * 0.5 + 0.5 * np.eye(3)}):
        f = ModeFilter(counting="soft", **kw).fit(seqs)
        T1 = f.transition_.copy()
        np.testing.assert_array_equal(f.fit(seqs).transition_, T1)  # the second fit started from T1 before
        np.testing.assert_array_equal(f.fit(other).fit(seqs).transition_, T1)
        np.testing.assert_array_equal(ModeFilter(counting="soft", **kw).fit(seqs).transition_, T1)
        fresh = clone(f)
        assert not hasattr(fresh, "transition_") and _same(fresh.get_params(), f.get_params())


def test_mode_filter_failed_fit_keeps_the_previous_estimate():
    seqs = [np.array([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0]])]
    f = ModeFilter().fit(seqs)
    T = f.transition_.copy()
    f.initial_belief = [1.0, 0.0, 0.0]  # wrong size for the 2 modes
    with pytest.raises(ValueError, match="a belief must be"):
        f.fit([np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 0.0]])])
    f.initial_belief = None
    np.testing.assert_array_equal(f.reset().transition_, T)


# ----------------------------------------------------------------------------- impedance policies
def _encoder(x, K, f, k):
    return np.concatenate([np.ravel(x), np.ravel(K), [f, k]])


def test_impedance_policy_stores_its_arguments_unchanged_and_validates_at_fit():
    from iocgym.agents.impedance_policy import ImpedancePolicy

    K = _K.copy()
    p = make("impedance-learned", reference=_REF, stiffness=K, normal_force=3, phase_index=np.int64(0))
    assert p.reference is _REF and p.stiffness is K and p.normal_force == 3 and isinstance(p.normal_force, int)
    assert isinstance(p.phase_index, np.int64) and not hasattr(p, "reference_")
    bad = ImpedancePolicy(_REF, K, normal_force=-1.0)  # accepted by the constructor
    with pytest.raises(ValueError, match="normal_force must be a finite number >= 0"):
        bad.fit()
    assert p.fit() is p and p.reference_ is not _REF and p.stiffness_ is not K


def test_impedance_policy_does_not_alias_the_callers_arrays_and_follows_set_params():
    K = _K.copy()
    p = make("impedance-learned", reference=_REF, stiffness=K, encoder=_encoder, phase_index=0)
    obs = np.array([0.5])
    a0 = p.act(obs)
    K *= 2.0  # the caller's array, changed in place after the policy started
    np.testing.assert_array_equal(p.act(obs), a0)
    p.set_params(stiffness=K)  # a replaced parameter is used from the next call on
    a1 = p.act(obs)
    np.testing.assert_array_equal(a1[2:6], 2.0 * a0[2:6])


def test_constant_impedance_policy_has_explicit_parameters():
    import inspect

    from iocgym.agents.impedance_policy import ConstantImpedancePolicy

    kinds = {p.kind for p in inspect.signature(ConstantImpedancePolicy.__init__).parameters.values()}
    assert inspect.Parameter.VAR_KEYWORD not in kinds
    low = make("constant-low", reference=_REF, encoder=_encoder, phase_index=0, stiffness=150)
    assert low.stiffness == 150 and isinstance(low.stiffness, int) and low.name == "constant-low"
    np.testing.assert_array_equal(low.act(np.array([0.3]))[2:6], [150.0, 0.0, 0.0, 150.0])
    twin = clone(low)
    np.testing.assert_array_equal(twin.act(np.array([0.3])), low.act(np.array([0.3])))
    with pytest.raises(ValueError, match="stiffness must be finite and >= 0 N/m"):
        low.set_params(stiffness=-1.0).command(0.5)


# ----------------------------------------------------------------------------- style adaptation
def _style_ensemble():
    from iocgym.agents.style_adaptation import TrajectoryStyleEnsemble

    t = np.linspace(0, 1, 20)
    rng = np.random.default_rng(3)
    A, B = np.stack([t * 0.1, 0.03 * t**2], 1), np.stack([t * 0.1, -0.03 * t**2], 1)
    X = np.concatenate([A + rng.normal(0, 1e-3, (6, 20, 2)), B + rng.normal(0, 1e-3, (6, 20, 2))])
    return TrajectoryStyleEnsemble(n_estimators=3, min_samples_leaf=3, random_state=0).fit(X)


def test_style_adaptation_policy_stores_unchanged_and_builds_at_reset():
    from iocgym.agents.style_adaptation import StyleAdaptationPolicy

    ens = _style_ensemble()
    pol = StyleAdaptationPolicy(ens, transition="sticky", stiffness=500, normal_force=3)
    assert pol.stiffness == 500 and isinstance(pol.normal_force, int) and not hasattr(pol, "filter_")
    with pytest.raises(ValueError, match="transition must be 'leaky'"):
        pol.reset()
    pol.set_params(transition="identity")
    assert pol.reset().filter_.transition == "identity"
    np.testing.assert_array_equal(pol.stiffness_, 500.0 * np.eye(2))
    twin = clone(pol)  # keeps the fitted ensemble
    assert twin.ensemble is ens and twin.reset().filter_.n_modes_ == ens.n_models_
    fresh = StyleAdaptationPolicy(ens, encoder=_encoder)
    obs = np.zeros(22)
    obs[14:16] = ens.means_[0, 0]
    assert fresh.act(obs).shape == (8,) and hasattr(fresh, "filter_")  # act resets a never-reset policy


# ----------------------------------------------------------------------------- IOC baselines
_DT = 0.05
_B = np.array([[_DT * _DT * 4], [_DT * 4]])


def _pend_f(X):
    w = X[:, 1] + _DT * (-9.81 / 0.5 * np.sin(X[:, 0]) - 0.4 * X[:, 1])
    return np.stack([np.mod(X[:, 0] + _DT * w, 2 * np.pi), w], axis=1)


def _pendulum(seed: int, n: int = 8, T: int = 16, speed: float = 1.0):
    rng = np.random.default_rng(seed)
    X = np.zeros((n, T, 2))
    X[:, 0] = np.column_stack([rng.uniform(np.pi - 1, np.pi + 1, n), rng.uniform(-speed, speed, n)])
    for t in range(T - 1):
        u = -3.0 * (X[:, t, :1] - np.pi) - 1.0 * X[:, t, 1:] + rng.normal(0, 1.0, (n, 1))
        X[:, t + 1] = _pend_f(X[:, t]) + u @ _B.T
        X[:, t + 1, 0] = np.mod(X[:, t + 1, 0], 2 * np.pi)
    return X, (X[:, :-1].reshape(-1, 2), X[:, 1:].reshape(-1, 2))


def _passive():
    return PassiveDynamics(f=_pend_f, B=_B, noise_cov=np.array([[2.0]]), dt=_DT)


@pytest.mark.parametrize("name", ["optv", "maxent-rbf"])
def test_a_shared_feature_map_object_is_copied_not_fitted_in_place(name):
    from iocgym.agents.baselines.features import RBFFeatures

    D1, tr1 = _pendulum(0)
    D2, tr2 = _pendulum(7, speed=4.0)
    fm = RBFFeatures(n_per_dim=3)
    kw = {"max_iter": 20} if name.startswith("maxent") else {}
    fit = (lambda a, D, tr: a.fit(tr, _passive(), trajectories=D)) if name.startswith("maxent") else \
        (lambda a, D, tr: a.fit(tr, _passive()))
    first = fit(make(name, quick=True, features=fm, **kw), D1, tr1)
    value = first.cost if name.startswith("maxent") else first.cost_to_go
    x = tr1[0][:5]
    c1 = value(x).copy()
    assert first.features_ is not fm and not hasattr(fm, "centers_")  # the caller's object is left unfitted
    fit(make(name, quick=True, features=fm, **kw), D2, tr2)
    np.testing.assert_array_equal(value(x), c1)


def test_optv_failed_refit_leaves_the_fitted_estimator_intact():
    D, tr = _pendulum(0)
    a = make("optv", quick=True).fit(tr, _passive())
    x = tr[0][:5]
    c1, features = a.cost_to_go(x), a.features_
    a.l2, a.cv = [1e-4, 1e-3], 1  # what set_params does
    _, tr2 = _pendulum(3, speed=4.0)
    with pytest.raises(ValueError, match="cv must be an integer"):
        a.fit(tr2, _passive())
    assert a.features_ is features
    np.testing.assert_array_equal(a.cost_to_go(x), c1)


def test_ensemble_ioc_failed_refit_leaves_the_fitted_estimator_intact():
    _, tr = _pendulum(0)
    e = make("ensemble-ioc", n_estimators=2, min_samples_leaf=10, random_state=0).fit(tr, _passive())
    x = tr[0][:3]
    t1 = e.predict_trajectory(x, 2)
    bad = PassiveDynamics(f=_pend_f, B=np.ones((3, 1)), noise_cov=np.array([[2.0]]), dt=_DT)
    with pytest.raises(ValueError, match="passive.B must have shape"):
        e.fit(tr, bad)  # refused after passive_ was replaced, before
    assert e.passive_ is not bad
    np.testing.assert_array_equal(e.predict_trajectory(x, 2), t1)


def test_gmm_predict_uses_the_fitted_covariance_type():
    rng = np.random.default_rng(0)
    images, motions = rng.random((30, 28, 28)), rng.normal(size=(30, 147))
    g = make("gmm-diag", quick=True, max_iter=5).fit(images, motions)
    p1 = g.predict(images[:4])
    g.set_params(covariance_type="full")
    np.testing.assert_array_equal(g.predict(images[:4]), p1)


# ----------------------------------------------------------------------------- not fitted yet
def test_not_fitted_errors_are_sklearns_and_hasattr_is_false():
    for name in ("structured-cost-ioc", "gaussian-trajectory"):
        agent = make(name, quick=True)
        assert not hasattr(agent, "covariances_")
        with pytest.raises(NotFittedError, match="is not fitted yet"):
            agent.log_partition()
    x = np.zeros((1, 2))
    for name, call in (("optv", lambda a: a.cost_to_go(x)), ("maxent-rbf", lambda a: a.cost(x)),
                       ("ensemble-ioc", lambda a: a.cost_to_go(x)), ("svr", lambda a: a.predict_next(x)),
                       ("sb3-bc", lambda a: a.act(np.zeros(3))), ("sb3-ppo", lambda a: a.act(np.zeros(3)))):
        with pytest.raises(NotFittedError, match="not fitted"):
            call(make(name, quick=True))
    with pytest.raises(NotFittedError, match="not set"):
        ModeFilter().update([0.0, 1.0])
    gmm = make("gmm-full", quick=True)
    with pytest.raises(RuntimeError, match="not fitted"):  # still a RuntimeError too, as before
        gmm.predict(np.zeros((1, 28, 28)))
    with pytest.raises(NotFittedError):
        gmm.predict(np.zeros((1, 28, 28)))


# ----------------------------------------------------------------------------- global random state
def _global_states():
    import torch

    return random.getstate(), np.random.get_state(), torch.random.get_rng_state()


def _assert_same_states(a, b):
    assert a[0] == b[0]
    assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1]))
    assert bool((a[2] == b[2]).all())


def test_behavior_cloning_leaves_the_global_torch_rng_alone_and_is_seeded():
    import torch

    from iocgym.datasets import Trajectories

    rng = np.random.default_rng(0)
    st = rng.uniform(-1, 1, (6, 6, 3))
    demos = Trajectories(states=st, actions=st[:, :-1, :2] * 0.5 + 0.1 * rng.normal(size=(6, 5, 2)))
    kw = dict(n_epochs=2, net_arch=(8,), batch_size=8, seed=4)
    torch.manual_seed(123)
    before = _global_states()
    a = make("sb3-bc", **kw).fit(demos)
    _assert_same_states(_global_states(), before)
    torch.manual_seed(999)  # another global state: the same clone for the same seed
    b = make("sb3-bc", **kw).fit(demos)
    np.testing.assert_array_equal(a.act(st[0]), b.act(st[0]))
    np.testing.assert_array_equal(a.losses_, b.losses_)


def test_sb3_agent_leaves_the_global_rngs_alone_and_has_public_fit_state(tmp_path):
    kw = dict(env_id="Pendulum-v1", total_timesteps=128, n_eval_episodes=1, seed=3,
              hyperparams={"n_envs": 1, "n_steps": 64, "batch_size": 32, "n_epochs": 1})
    random.seed(1)
    np.random.seed(2)
    before = _global_states()
    a = make("sb3-ppo", quick=True, **kw).fit()
    _assert_same_states(_global_states(), before)
    np.random.seed(77)
    b = make("sb3-ppo", quick=True, **kw).fit()
    obs = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    np.testing.assert_array_equal(a.act(obs), b.act(obs))
    assert a.env_id_ == "Pendulum-v1" and a.env_kwargs_ == {} and a.env_wrapper_ is None
    assert a._env_kwargs is a.env_kwargs_  # the former private name still reads
    before = _global_states()
    loaded = type(a).load(a.save(tmp_path / "ppo"))
    _assert_same_states(_global_states(), before)
    assert loaded.env_id_ == "Pendulum-v1" and loaded.env_kwargs_ == {}
    np.testing.assert_array_equal(loaded.act(obs), a.act(obs))
    old = type(a).__new__(type(a))  # an agent pickled with the former private attribute names
    old.__setstate__({"_env_id": "Pendulum-v1", "_env_kwargs": {"g": 9.81}, "_env_wrapper": None})
    assert old.env_id_ == "Pendulum-v1" and old.env_kwargs_ == {"g": 9.81} and old._env_id == "Pendulum-v1"


def test_feature_maps_before_fit_raise_not_fitted():
    from sklearn.exceptions import NotFittedError

    from iocgym.agents.baselines.features import QuadraticFeatures, RBFFeatures

    for features in (RBFFeatures(), QuadraticFeatures()):
        for method in ("transform", "gradient", "hessian"):
            with pytest.raises(NotFittedError):
                getattr(features, method)(np.zeros((1, 2)))
