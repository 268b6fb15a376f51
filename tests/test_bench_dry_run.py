"""``BenchmarkConfig(dry_run=True)``: every built-in benchmark checks its configuration exactly as a
real run would and returns ``None`` before any work (no training, nothing written)."""

from __future__ import annotations

import re

import pytest

from iocgym.benchmarks import BENCHMARKS, get_benchmark
from iocgym.benchmarks.common import BenchmarkConfig

# the benchmarks whose checks read UJI v1 files (writers, labels or sample names)
NEEDS_UJI = ("handwriting-synthesis", "handwriting-adaptation", "image-motion-data")
# benchmarks that run no agents at all (PROTOCOL None and config.agents unused)
AGENTLESS = ("env-speed", "allegro-decoding", "handwriting-adaptation", "image-motion-data")


@pytest.fixture
def no_work(monkeypatch):
    """Expensive entry points replaced by a failure: a dry run must reach none of them."""
    import gymnasium

    from iocgym.benchmarks import parallel
    from iocgym.datasets import pendulum

    def refuse(what):
        def fail(*args, **kwargs):
            raise AssertionError(f"a dry run called {what}")
        return fail

    monkeypatch.setattr(gymnasium, "make", refuse("gymnasium.make"))
    monkeypatch.setattr(parallel, "run_tasks", refuse("run_tasks (training / work units)"))
    monkeypatch.setattr(pendulum, "solve_pendulum", refuse("solve_pendulum (value iteration)"))
    monkeypatch.setattr(pendulum, "pendulum_demonstrations", refuse("pendulum_demonstrations"))


def _dry(name, out, **kw):
    return get_benchmark(name).run(BenchmarkConfig(out=out, quick=True, progress=False, dry_run=True, **kw))


def test_every_builtin_benchmark_supports_dry_runs():
    for name in BENCHMARKS:
        assert getattr(get_benchmark(name), "SUPPORTS_DRY_RUN", False) is True, name


@pytest.mark.parametrize("name", [n for n in BENCHMARKS if n not in NEEDS_UJI])
def test_dry_run_returns_none_and_writes_nothing(name, tmp_path, no_work):
    out = tmp_path / "out"
    assert _dry(name, out) is None  # no_work: no env made, no data generated, nothing trained
    assert not out.exists() and not any(tmp_path.iterdir())


@pytest.mark.parametrize("name", NEEDS_UJI)
def test_dry_run_of_the_uji_benchmarks(name, tmp_path, uji_v1_dir, no_work):
    out = tmp_path / "out"
    options = {"uji_root": str(uji_v1_dir)} if name == "image-motion-data" else {}
    assert _dry(name, out, options=options) is None
    assert not out.exists() and not any(tmp_path.iterdir())


def test_dry_run_checks_agents_and_data_dependent_options(tmp_path, uji_v1_dir, no_work):
    out = tmp_path / "out"
    # benchmarks that use config.agents take (valid) agents in a dry run ...
    assert _dry("mail-delivery", out, agents=["multimode-cloner"]) is None
    assert _dry("mail-delivery-tables", out, agents=["multimode-cloner"]) is None
    assert _dry("handwriting-synthesis", out, agents=["lognormal-handwriting"]) is None
    assert _dry("kuka-impedance", out, agents=["constant-low"]) is None
    # ... and refuse bad ones, as the real run does
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        _dry("mail-delivery", out, agents=["nope"])
    with pytest.raises(ValueError, match="unknown agent 'svr' for mail-delivery-tables"):
        _dry("mail-delivery-tables", out, agents=["svr"])
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        _dry("handwriting-synthesis", out, agents=["nope"])
    with pytest.raises(ValueError, match="cannot make agent 'lognormal-handwriting'"):
        _dry("handwriting-synthesis", out, options={"agent.n_pointz": 3})
    with pytest.raises(ValueError, match=r"agent\(s\) \['svr'\] do not implement Policy"):
        _dry("kuka-impedance", out, agents=["svr"])
    with pytest.raises(ValueError, match="does not implement TrajectoryLearner"):
        _dry("letter-encoding", out, agents=["svr"])
    with pytest.raises(ValueError, match=r"agent\(s\) \['sb3-ppo'\] implement none of"):
        _dry("pendulum", out, agents=["sb3-ppo"])
    with pytest.raises(ValueError, match="does not implement ImageToMotion"):
        _dry("image-to-motion", out, agents=["assoc-vae", "svr"])
    # checks that need the data read it
    with pytest.raises(ValueError, match=r"unknown UJI v1 writer\(s\) \['w99'\]"):
        _dry("image-motion-data", out, options={"writers": "w01,w99", "uji_root": str(uji_v1_dir)})
    with pytest.raises(ValueError, match="handwriting-adaptation option initial: unknown sample 'w99-1'"):
        _dry("handwriting-adaptation", out, options={"initial": "w99-1"})
    with pytest.raises(ValueError, match=r"handwriting-synthesis option labels: unknown label\(s\) \['#'\]"):
        _dry("handwriting-synthesis", out, options={"labels": "a,#"})
    assert not out.exists()


# (benchmark, bad options): each refused with "<benchmark> option <key> ..." by the real run, before any work
BAD = [
    ("pendulum", {"discount": "abc"}),
    ("pendulum", {"n_fit": 100}),
    ("pendulum", {"n_demos": 0}),
    ("pendulum", {"n_test_traj": 30}),
    ("pendulum", {"discount": 1.0}),
    ("pendulum", {"sensor_noise": -1}),
    ("pendulum", {"ensemble_sizes": "5,0"}),
    ("env-speed", {"steps": 0}),
    ("env-speed", {"envs": "iocgym/Nope-v0"}),
    ("sb3", {"timesteps": -5}),
    ("sb3", {"threads": 0}),
    ("sb3", {"n_eval": 0}),
    ("kuka-impedance", {"learner": "bogus"}),
    ("kuka-impedance", {"robot": "ur5"}),
    ("kuka-impedance", {"k_low": 3000.0}),
    ("kuka-impedance", {"push_duration": 0.0}),
    ("letter-encoding", {"folds": 9}),
    ("letter-encoding", {"dt": -0.1}),
    ("letter-encoding", {"letters": "Q"}),
    ("allegro-decoding", {"word": "hello"}),
    ("allegro-decoding", {"decode_covariance": "banded"}),
    ("allegro-decoding", {"word_steps": 1}),
    ("allegro-decoding", {"decode_pre_damping": -1.0}),
    ("image-to-motion", {"early_stopping": "never"}),
    ("image-to-motion", {"refit_ridge": -1.0}),
    ("image-to-motion", {"latent_grid": "0"}),
    ("image-to-motion", {"symbols": "circle"}),
    ("mail-delivery", {"part": "table"}),
    ("mail-delivery", {"trials": 0}),
    ("mail-delivery", {"person": "stubborn"}),  # a tables option, checked before any part runs
    ("mail-delivery-tables", {"gif": "maybe"}),
    ("mail-delivery-tables", {"shrinkage": 2.0}),
    ("handwriting-adaptation", {"switch_prob": 2.0}),
    ("handwriting-adaptation", {"directions": "up"}),
    ("handwriting-synthesis", {"naive_sd": -1.0}),
    ("image-motion-data", {"n_per_char": 0}),
]


@pytest.mark.parametrize("name,options", BAD, ids=[f"{n}-{next(iter(o))}" for n, o in BAD])
def test_a_dry_run_raises_the_real_runs_error(name, options, tmp_path, no_work):
    module = get_benchmark(name)
    out = tmp_path / "out"
    with pytest.raises(ValueError) as dry:
        module.run(BenchmarkConfig(out=out, quick=True, progress=False, options=dict(options), dry_run=True))
    with pytest.raises(ValueError) as real:  # refused before the work (no_work would raise AssertionError)
        module.run(BenchmarkConfig(out=out, quick=True, progress=False, options=dict(options)))
    assert str(dry.value) == str(real.value)
    key = next(iter(options))
    # mail-delivery checks the options of its tables part with mail-delivery-tables' own messages
    names = (name, "mail-delivery-tables") if name == "mail-delivery" else (name,)
    assert re.match(rf"({'|'.join(map(re.escape, names))}) option {key}[ :]", str(real.value)), str(real.value)
    assert not out.exists()


@pytest.mark.parametrize("name", AGENTLESS)
def test_agentless_benchmarks_refuse_agents(name, tmp_path):
    module = get_benchmark(name)
    for dry_run in (True, False):
        with pytest.raises(ValueError, match=rf"^{name} takes no agents \(.+\); got \['svr'\]$"):
            module.run(BenchmarkConfig(out=tmp_path / "out", quick=True, progress=False, agents=["svr"], dry_run=dry_run))
    assert not (tmp_path / "out").exists()


def test_env_speed_says_why_it_takes_no_agents(tmp_path):
    with pytest.raises(ValueError) as err:
        _dry("env-speed", tmp_path / "out", agents=["svr"])
    assert str(err.value) == "env-speed takes no agents (it times every registered environment); got ['svr']"
