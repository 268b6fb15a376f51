"""Scale-out (iocgym.benchmarks.parallel): the same numbers from every backend, in task order."""

from __future__ import annotations

import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from iocgym.benchmarks import parallel
from iocgym.benchmarks.common import BenchmarkResult


def _draw(task):
    """A seeded draw that takes longer for early tasks (so workers finish out of order)."""
    seed, delay = task
    time.sleep(delay)
    return float(np.random.default_rng(seed).normal(size=4).sum())


FAKE = textwrap.dedent('''
    """A tiny benchmark module following the iocgym convention (for the sweep tests)."""
    import numpy as np
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake"
    PROTOCOL = None
    DEFAULT_AGENTS = ["a", "b"]

    def run(config):
        rng = np.random.default_rng([config.seed, len(config.agents[0])])
        scale = float(config.options.get("scale", 1.0))
        rows = [{"agent": config.agents[0], "score": scale * float(rng.normal()), "train time (s)": rng.uniform()},
                {"agent": config.agents[0], "score": float("nan"), "train time (s)": 0.0}]
        return finish(BenchmarkResult("fake", rows, ["agent", "score", "train time (s)"]), config.out, echo=False)
''')


# a benchmark that adds a reference row to every run (as pendulum's "demonstrations" row)
FAKE_REFERENCE = textwrap.dedent('''
    """A tiny benchmark whose every run also reports a reference row that no agent produced."""
    import time
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake with a reference row"
    PROTOCOL = None
    DEFAULT_AGENTS = ["a", "bb"]

    def run(config):
        rows = [{"agent": "reference", "score": float(config.seed), "train time (s)": time.perf_counter()},
                {"agent": config.agents[0], "score": float(len(config.agents[0])), "train time (s)": 0.0}]
        return finish(BenchmarkResult("fake", rows, ["agent", "score", "train time (s)"]), config.out, echo=False)
''')


# a benchmark whose work units go through run_tasks (as sb3 / kuka-impedance / mail-delivery do)
FAKE_UNITS = textwrap.dedent('''
    """A tiny benchmark that distributes its work units through run_tasks."""
    import os
    import numpy as np
    from iocgym.benchmarks.common import BenchmarkResult, finish
    from iocgym.benchmarks.parallel import run_tasks

    DESCRIPTION = "fake with units"
    PROTOCOL = None
    DEFAULT_AGENTS = ["a", "bb", "ccc"]
    PARALLEL_UNITS = "one draw per agent"

    def unit(task):
        seed, agent = task
        return {"agent": agent, "score": float(np.random.default_rng([seed, len(agent)]).normal()), "pid": os.getpid()}

    def run(config):
        agents = config.agents or DEFAULT_AGENTS
        rows = run_tasks(unit, [(config.seed, a) for a in agents], n_jobs=config.n_jobs)
        return finish(BenchmarkResult("fake-units", rows, ["agent", "score"]), config.out, echo=False)
''')


# a benchmark without agents (as env-speed / allegro-decoding): config.agents stays None
FAKE_NO_AGENTS = textwrap.dedent('''
    """A tiny benchmark that runs no agents."""
    import numpy as np
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake without agents"
    PROTOCOL = None
    DEFAULT_AGENTS = []

    def run(config):
        assert config.agents is None
        rows = [{"stage": "only", "score": float(np.random.default_rng(config.seed).normal())}]
        return finish(BenchmarkResult("fake-no-agents", rows, ["stage", "score"]), config.out, echo=False)
''')


# a benchmark that honours config.dry_run (as every built-in one does): its options are checked
# first, then a dry run returns; LOG records the dry runs
FAKE_CHECKED = textwrap.dedent('''
    """A tiny benchmark with an option check and dry-run support."""
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake with checks"
    PROTOCOL = None
    DEFAULT_AGENTS = ["a", "b"]
    SUPPORTS_DRY_RUN = True
    LOG = []

    def run(config):
        scale = config.options.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)):
            raise ValueError(f"checked option scale must be a number, got {scale!r}")
        if config.dry_run:
            LOG.append((config.agents, dict(config.options), config.seed, config.quick))
            return None
        if scale == 13:  # passes the checks, fails deep in the run
            raise RuntimeError("unlucky scale\\nsecond line")
        rows = [{"agent": config.agents[0], "score": float(scale) * (config.seed + 1)}]
        return finish(BenchmarkResult("checked", rows, ["agent", "score"]), config.out, echo=False)
''')


# a benchmark that builds its agent by name in the worker, as the built-in ones do
FAKE_MAKES = textwrap.dedent('''
    """A tiny benchmark whose cell makes its agent from the registry."""
    from iocgym.agents import make
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake that makes its agent"
    PROTOCOL = None
    DEFAULT_AGENTS = []

    def run(config):
        agent = make(config.agents[0], scale=2.0)
        rows = [{"agent": config.agents[0], "score": agent.score(config.seed)}]
        return finish(BenchmarkResult("makes", rows, ["agent", "score"]), config.out, echo=False)
''')


# a benchmark that logs each run it does (one line per run in the file of option "log")
FAKE_COUNTED = textwrap.dedent('''
    """A tiny benchmark that records every run, to see which cells a resumed sweep runs again."""
    from pathlib import Path
    import numpy as np
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake that counts its runs"
    PROTOCOL = None
    DEFAULT_AGENTS = []

    def run(config):
        scale = float(config.options.get("scale", 1.0))
        with Path(config.options["log"]).open("a") as log:
            log.write(f"{config.agents[0]} {config.seed} {scale}\\n")
        if scale == 13.0:
            raise RuntimeError("unlucky scale")
        rows = [{"agent": config.agents[0], "score": np.float64(scale * (config.seed + 1)), "n": np.int64(3),
                 "note": "x", "missing": float("nan")}]
        if config.options.get("float32"):  # a value JSON would give back as another number
            rows[0]["score"] = np.float32(0.1)
        return finish(BenchmarkResult("counted", rows, ["agent", "score", "n", "note", "missing"]), config.out,
                      echo=False)
''')


# a benchmark that catches its agent's failure and reports it in BenchmarkResult.failed (as pendulum does)
FAKE_CAUGHT = textwrap.dedent('''
    """A tiny benchmark that keeps going when its agent fails, and says so in result.failed."""
    from iocgym.benchmarks.common import BenchmarkResult, finish

    DESCRIPTION = "fake that catches failures"
    PROTOCOL = None
    DEFAULT_AGENTS = []

    def run(config):
        sizes = config.options.get("sizes", [1])
        rows = [{"agent": config.agents[0], "score": float(sum(sizes))}]
        failed = [f"{config.agents[0]}: RuntimeError: broke"] if config.agents[0] == "broken" else []
        return finish(BenchmarkResult("caught", rows, ["agent", "score"], failed=failed), config.out, echo=False)
''')


@pytest.fixture
def fake_benchmark(tmp_path, monkeypatch):
    (tmp_path / "iocgym_fake").mkdir()
    (tmp_path / "iocgym_fake" / "__init__.py").write_text("")
    (tmp_path / "iocgym_fake" / "bench.py").write_text(FAKE)
    (tmp_path / "iocgym_fake" / "units.py").write_text(FAKE_UNITS)
    (tmp_path / "iocgym_fake" / "no_agents.py").write_text(FAKE_NO_AGENTS)
    (tmp_path / "iocgym_fake" / "checked.py").write_text(FAKE_CHECKED)
    (tmp_path / "iocgym_fake" / "reference.py").write_text(FAKE_REFERENCE)
    (tmp_path / "iocgym_fake" / "makes.py").write_text(FAKE_MAKES)
    (tmp_path / "iocgym_fake" / "counted.py").write_text(FAKE_COUNTED)
    (tmp_path / "iocgym_fake" / "caught.py").write_text(FAKE_CAUGHT)
    monkeypatch.syspath_prepend(str(tmp_path))
    import os

    # for the worker processes (loky, Ray), in front of what was there
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=True)  # workers started earlier did not see PYTHONPATH
    yield "iocgym_fake.bench"
    for name in ("iocgym_fake.bench", "iocgym_fake.units", "iocgym_fake.no_agents", "iocgym_fake.checked",
                 "iocgym_fake.reference", "iocgym_fake.makes", "iocgym_fake.counted", "iocgym_fake.caught",
                 "iocgym_fake"):
        sys.modules.pop(name, None)


def test_grid_is_the_cartesian_product():
    assert parallel.grid(None) == [{}]
    assert parallel.grid({"a": [1, 2], "b": ["x"]}) == [{"a": 1, "b": "x"}, {"a": 2, "b": "x"}]
    with pytest.raises(ValueError, match="non-empty list"):
        parallel.grid({"a": []})
    with pytest.raises(ValueError, match="non-empty list"):
        parallel.grid({"a": "12"})


def test_loky_returns_the_serial_results_in_task_order():
    tasks = [(s, d) for s, d in zip(range(6), [0.3, 0.2, 0.1, 0.0, 0.0, 0.0])]
    expect = [float(np.random.default_rng(s).normal(size=4).sum()) for s, _ in tasks]  # independent recomputation
    assert parallel.run_tasks(_draw, tasks, n_jobs=1) == expect
    assert parallel.run_tasks(_draw, tasks, n_jobs=2, backend="loky") == expect


def test_bad_backend_and_jobs():
    with pytest.raises(ValueError, match="backend"):
        parallel.run_tasks(_draw, [(0, 0)], backend="dask")
    with pytest.raises(ValueError, match="n_jobs"):
        parallel.run_tasks(_draw, [(0, 0)], n_jobs=0)


def test_sweep_stacks_cells_and_parallel_equals_serial(fake_benchmark, tmp_path):
    kw = dict(agents=["a", "bb"], seeds=[0, 1], settings={"scale": [1.0, 2.0]}, progress_bar=False, echo=False)
    serial = parallel.run_sweep(fake_benchmark, out=tmp_path / "s", n_jobs=1, **kw)
    assert serial.columns == ["agent", "seed", "scale", "score", "train time (s)"]
    assert len(serial.rows) == 2 * 2 * 2 * 2  # settings x agents x seeds x rows per run
    first = serial.rows[0]
    assert (first["agent"], first["seed"], first["scale"]) == ("a", 0, 1.0)
    assert first["score"] == pytest.approx(float(np.random.default_rng([0, 1]).normal()))
    doubled = [r for r in serial.rows if r["scale"] == 2.0 and r["agent"] == "a" and r["seed"] == 0][0]
    assert doubled["score"] == pytest.approx(2 * first["score"])
    assert (tmp_path / "s" / "table.md").is_file()
    report = parallel.compare_serial_parallel(fake_benchmark, n_jobs=2, out=tmp_path / "c", **kw)
    assert report["identical"] and report["speedup"] > 0
    # a changed number is noticed, a changed timing is not
    other = BenchmarkResult("x", [dict(r) for r in serial.rows], list(serial.columns))
    other.rows[0]["train time (s)"] += 1.0
    assert parallel.same_numbers(serial, other)
    other.rows[0]["score"] += 1e-12
    assert not parallel.same_numbers(serial, other)


T_975_DF2 = 4.302652729911275  # Student t, 97.5% quantile, 2 degrees of freedom (published tables)


def test_sweep_over_seeds_writes_means_and_t_intervals(fake_benchmark, tmp_path):
    import csv
    import statistics

    res = parallel.run_sweep(fake_benchmark, agents=["a", "bb"], seeds=[0, 1, 2], settings={"scale": [1.0, 2.0]},
                             out=tmp_path / "s", progress_bar=False, echo=False)
    summary = {(r["agent"], float(r["scale"]), i % 2): r
               for i, r in enumerate(csv.DictReader((tmp_path / "s" / "summary.csv").open()))}
    assert len(summary) == 2 * 2 * 2  # agents x settings x the run's two rows
    for agent, scale in [("a", 1.0), ("bb", 2.0)]:
        cells = [r for r in res.rows if (r["agent"], r["scale"]) == (agent, scale)]
        scores = [r["score"] for r in cells if r["score"] == r["score"]]  # the first row of each seed
        times = [r["train time (s)"] for r in cells][::2]
        row = summary[(agent, scale, 0)]
        assert row["seeds"] == "3"
        mean, sd = statistics.mean(scores), statistics.stdev(scores)
        assert float(row["score"]) == pytest.approx(mean)
        assert float(row["score sd"]) == pytest.approx(sd)
        assert float(row["score ci95 low"]) == pytest.approx(mean - T_975_DF2 * sd / 3 ** 0.5)
        assert float(row["score ci95 high"]) == pytest.approx(mean + T_975_DF2 * sd / 3 ** 0.5)
        assert float(row["train time (s)"]) == pytest.approx(statistics.median(times))  # timing: the median
        second = summary[(agent, scale, 1)]  # NaN in every seed, the same 0.0 timing
        assert second["score"] == "nan" and second["score sd"] == "" and float(second["train time (s)"]) == 0.0
    md = (tmp_path / "s" / "summary.md").read_text()
    row = summary[("a", 1.0, 0)]
    assert f"| a | 1 | 3 | {float(row['score']):.4g} [{float(row['score ci95 low']):.4g}, " in md
    assert "3 seeds" in md and "Student-t" in md
    # one seed: nothing to summarize
    parallel.run_sweep(fake_benchmark, agents=["a"], seeds=[0], out=tmp_path / "one", progress_bar=False, echo=False)
    assert not (tmp_path / "one" / "summary.md").exists()


def test_seed_summary_matches_rows_by_run_order():
    rows = [{"agent": "x", "seed": s, "kind": k, "M": m, "v": v, "case": f"K={10 + s}"}
            for s, offset in ((0, 0.0), (1, 1.0)) for k, m, v in
            (("own", 5, 1 + offset), ("own", 50, 10 + offset), ("held-out", "", "n/a" if offset else 100.0))]
    rows += [{"agent": "y", "seed": 0, "kind": "own", "M": 5, "v": 1.0, "case": ""},  # y: 2 rows in seed 0, 1 in seed 1
             {"agent": "y", "seed": 0, "kind": "own", "M": 50, "v": 2.0, "case": ""},
             {"agent": "y", "seed": 1, "kind": "own", "M": 50, "v": 3.0, "case": ""}]
    out = parallel.summarize_seeds(rows, ["agent", "seed", "kind", "M", "v", "case"], [], per_agent=True)
    got = [(r["agent"], r["kind"], r["M"], r["seeds"], r["v"], r["case"]) for r in out.rows]
    assert got == [("x", "own", 5, 2, 1.5, "K=10 / K=11"), ("x", "own", 50, 2, 10.5, "K=10 / K=11"),
                   ("x", "held-out", "", 2, 100.0, "K=10 / K=11")]  # n/a left out: one value, no interval
    assert "v ci95 low" in out.rows[0] and "v ci95 low" not in out.rows[2]
    # rows that cannot be matched are not mixed (M = 5 of one seed with M = 50 of the other), but noted
    assert any("not summarized: agent y gives 1 or 2 rows" in n for n in out.notes)


def test_sweep_keeps_a_reference_row_once_per_seed_and_setting(fake_benchmark, tmp_path):
    res = parallel.run_sweep("iocgym_fake.reference", agents=["a", "bb", "ccc"], seeds=[0, 1],
                             settings={"x": [1, 2]}, out=tmp_path / "r", progress_bar=False, echo=False)
    reference = [(r["seed"], r["x"]) for r in res.rows if r["agent"] == "reference"]
    assert sorted(reference) == [(0, 1), (0, 2), (1, 1), (1, 2)]  # not once per agent (3x)
    assert len(res.rows) == 4 + 3 * 2 * 2
    assert "3 agents x 2 seeds x 2 settings" in res.notes[0]
    one = parallel.run_sweep("iocgym_fake.reference", agents=["a"], seeds=[0], out=tmp_path / "one",
                             progress_bar=False, echo=False)
    assert "1 agent x 1 seed x 1 setting)" in one.notes[0]


def test_sweep_without_agents_runs_the_benchmarks_defaults(fake_benchmark, tmp_path):
    from types import SimpleNamespace

    from iocgym.benchmarks import get_benchmark

    pendulum = parallel.sweep_agents(get_benchmark("pendulum"))  # DEFAULT_AGENTS None: every learner of its protocol
    assert {"ensemble-ioc", "maxent-rbf", "gpirl", "optv", "svr"} <= set(pendulum) and "assoc-vae" not in pendulum
    assert parallel.sweep_agents(get_benchmark("kuka-impedance")) == ["impedance-learned", "constant-low",
                                                                      "constant-high"]
    assert parallel.sweep_agents(get_benchmark("handwriting-adaptation")) == [None]  # its own variants, not agents
    assert parallel.sweep_agents(SimpleNamespace(DEFAULT_AGENTS=[])) == [None]
    # a sweep of an agent-less benchmark: one default run per seed, no agent column
    result = parallel.run_sweep("iocgym_fake.no_agents", agents=None, seeds=[4, 5], out=tmp_path / "n",
                                progress_bar=False, echo=False)
    assert result.columns == ["seed", "stage", "score"]
    assert [r["score"] for r in result.rows] == [float(np.random.default_rng(s).normal()) for s in (4, 5)]
    assert "the benchmark's default agents x 2 seeds" in result.notes[0]
    with pytest.raises(ValueError, match="non-negative"):
        parallel.run_sweep(fake_benchmark, agents=["a"], seeds=[-1], out=tmp_path / "x")


def test_sweep_prechecks_every_cell_before_running_any(fake_benchmark, tmp_path):
    import importlib

    checked = importlib.import_module("iocgym_fake.checked")
    # a bad value in the second setting: refused before the first cell runs (nothing written)
    with pytest.raises(ValueError, match="checked option scale must be a number, got 'x'"):
        parallel.run_sweep("iocgym_fake.checked", agents=["a", "b"], seeds=[3, 4], settings={"scale": [1.0, "x"]},
                           out=tmp_path / "bad", progress_bar=False, echo=False)
    assert not (tmp_path / "bad").exists()
    # valid: one dry run per (agent, setting), with the cell's options and quick and the first seed
    checked.LOG.clear()
    result = parallel.run_sweep("iocgym_fake.checked", agents=["a", "b"], seeds=[3, 4], settings={"scale": [1.0, 2.0]},
                                options={"extra": 1}, quick=True, out=tmp_path / "ok", progress_bar=False, echo=False)
    assert checked.LOG == [(["a"], {"extra": 1, "scale": 1.0}, 3, True), (["b"], {"extra": 1, "scale": 1.0}, 3, True),
                           (["a"], {"extra": 1, "scale": 2.0}, 3, True), (["b"], {"extra": 1, "scale": 2.0}, 3, True)]
    assert [r["score"] for r in result.rows] == [4.0, 5.0, 4.0, 5.0, 8.0, 10.0, 8.0, 10.0]
    assert parallel.precheck(checked, []) == 0
    # a module without SUPPORTS_DRY_RUN is not pre-checked: the bad cell fails as it runs, the good one is kept
    with pytest.raises(parallel.SweepCellsFailed, match="1 of 2 sweep cells failed"):
        parallel.run_sweep(fake_benchmark, agents=["a"], seeds=[0], settings={"scale": [1.0, "x"]},
                           out=tmp_path / "third-party", progress_bar=False, echo=False)
    assert (tmp_path / "third-party" / "cells").is_dir() and (tmp_path / "third-party" / "table.md").is_file()


def test_sweep_of_a_builtin_benchmark_refuses_a_bad_grid_value_before_any_cell(tmp_path):
    """``iocgym sweep pendulum --quick --grid discount=0.9,abc``: the option's error, no cell run."""
    out = tmp_path / "sweep"
    with pytest.raises(ValueError, match="^pendulum option discount must be a finite number, got 'abc'$"):
        parallel.run_sweep("pendulum", agents=None, seeds=[0, 1], settings={"discount": [0.9, "abc"]}, quick=True,
                           out=out, progress_bar=False, echo=False)
    assert not out.exists()  # not even out/cells: no cell ran
    with pytest.raises(ValueError, match="^pendulum option n_fit must satisfy"):
        parallel.compare_serial_parallel("pendulum", agents=["svr"], seeds=[0], settings={"n_fit": [10, 100]},
                                         quick=True, out=tmp_path / "compare", progress_bar=False, echo=False)
    assert not (tmp_path / "compare").exists()


def test_run_benchmark_dry_run_starts_no_backend(fake_benchmark, tmp_path):
    import importlib

    from iocgym.benchmarks.common import BenchmarkConfig

    checked = importlib.import_module("iocgym_fake.checked")
    config = BenchmarkConfig(out=tmp_path / "d", agents=["a"], n_jobs=2, dry_run=True)
    assert parallel.run_benchmark(checked, config, backend="loky") is None
    assert not (tmp_path / "d").exists()
    with pytest.raises(ValueError, match="ray backend only"):
        parallel.run_benchmark(checked, config, backend="loky", address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="unknown backend"):
        parallel.run_benchmark(checked, config, backend="dask")


def test_benchmark_config_rejects_bad_seeds_and_jobs(tmp_path):
    import os

    from iocgym.benchmarks.common import BenchmarkConfig

    for seed in (-1, 1.5, "0", True):
        with pytest.raises(ValueError, match="seed must be a non-negative integer"):
            BenchmarkConfig(out=tmp_path, seed=seed)
    for n_jobs in (0, -2, 2.0):
        with pytest.raises(ValueError, match="n_jobs must be a positive integer or -1"):
            BenchmarkConfig(out=tmp_path, n_jobs=n_jobs)
    assert BenchmarkConfig(out=tmp_path, n_jobs=-1).n_jobs == (os.cpu_count() or 1)
    assert BenchmarkConfig(out=tmp_path, seed=np.int64(7)).seed == 7
    assert BenchmarkConfig(out=tmp_path).dry_run is False and BenchmarkConfig(out=tmp_path, dry_run=True).dry_run
    with pytest.raises(ValueError, match="dry_run must be True or False"):
        BenchmarkConfig(out=tmp_path, dry_run="false")


def _units_config(out, n_jobs=1):
    from iocgym.benchmarks.common import BenchmarkConfig

    return BenchmarkConfig(out=out, seed=3, progress=False, n_jobs=n_jobs)


def test_run_benchmark_puts_the_units_on_the_backend(fake_benchmark, tmp_path):
    import importlib
    import os

    units = importlib.import_module("iocgym_fake.units")
    expect = [float(np.random.default_rng([3, len(a)]).normal()) for a in units.DEFAULT_AGENTS]  # recomputed
    serial = parallel.run_benchmark(units, _units_config(tmp_path / "s"))
    assert [r["score"] for r in serial.rows] == expect and {r["pid"] for r in serial.rows} == {os.getpid()}
    on_loky = parallel.run_benchmark(units, _units_config(tmp_path / "l", n_jobs=2), backend="loky")
    assert [r["score"] for r in on_loky.rows] == expect
    assert os.getpid() not in {r["pid"] for r in on_loky.rows}  # the units really ran in worker processes
    assert "backend loky, 2 worker(s) (1 parallel stage(s))" in (tmp_path / "l" / "table.md").read_text()
    # a benchmark without run_tasks units runs serially and says how to parallelize it
    bench = importlib.import_module("iocgym_fake.bench")
    from iocgym.benchmarks.common import BenchmarkConfig

    with pytest.warns(UserWarning, match="iocgym sweep"):
        parallel.run_benchmark(bench, BenchmarkConfig(out=tmp_path / "b", agents=["a"], n_jobs=2), backend="loky")
    with pytest.raises(ValueError, match="address"):
        parallel.run_benchmark(units, _units_config(tmp_path / "x"), address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="ray backend only"):
        parallel.run_benchmark(units, _units_config(tmp_path / "x"), backend="loky", address="127.0.0.1:6379")


def test_bench_command_line_backend_errors(monkeypatch, capsys):
    from iocgym.cli import main

    assert main(["bench", "sb3", "--quick", "--address", "auto"]) == 2
    assert "--address needs --backend ray" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the ray extra were not installed
    assert main(["bench", "sb3", "--quick", "--backend", "ray", "--quiet"]) == 2
    assert "pip install 'iocgym[ray]'" in capsys.readouterr().err


def test_ray_backend_matches_serial(fake_benchmark, tmp_path):
    """Against a local Ray instance (2 CPUs, no dashboard), shared by all checks and shut down after."""
    import importlib

    ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]'; CI installs it)")
    from iocgym.benchmarks import sb3
    from iocgym.benchmarks.common import BenchmarkConfig

    kw = dict(agents=["a", "bb"], seeds=[0, 1], progress_bar=False, echo=False)
    serial = parallel.run_sweep(fake_benchmark, out=tmp_path / "s", n_jobs=1, **kw)
    units = importlib.import_module("iocgym_fake.units")
    units_serial = parallel.run_benchmark(units, _units_config(tmp_path / "us"))

    def sb3_config(out, n_jobs):  # a real benchmark end to end: quick PPO on the pendulum
        return BenchmarkConfig(out=out, quick=True, agents=["sb3-ppo"], progress=False, n_jobs=n_jobs,
                               options={"envs": "iocgym/InvertedPendulum-v0", "n_eval": 2})

    sb3_serial = sb3.run(sb3_config(tmp_path / "bs", 1))
    assert not ray.is_initialized()
    with parallel.backend_scope("ray", n_jobs=2) as scope:
        assert scope.ray_started and ray.is_initialized()
        session_root = parallel._RAY_TEMP
        assert session_root is not None and Path(session_root).is_dir()
        on_ray = parallel.run_sweep(fake_benchmark, out=tmp_path / "r", n_jobs=2, backend="ray", **kw)
        units_ray = parallel.run_benchmark(units, _units_config(tmp_path / "ur", n_jobs=2), backend="ray")
        sb3_ray = parallel.run_benchmark(sb3, sb3_config(tmp_path / "br", 2), backend="ray")
        assert ray.is_initialized()  # the inner scopes reused this instance
    assert not ray.is_initialized()
    assert not Path(session_root).exists()  # Ray's session folder went with the instance
    assert parallel.same_numbers(serial, on_ray)
    assert [r["score"] for r in units_ray.rows] == [r["score"] for r in units_serial.rows]
    assert parallel.same_numbers(sb3_serial, sb3_ray)
    assert "backend ray" in (tmp_path / "br" / "table.md").read_text()


def test_sweep_command_line(fake_benchmark, tmp_path, capsys):
    from iocgym.cli import main

    assert main(["sweep", fake_benchmark, "--agents", "a,bb", "--seeds", "0,1", "--grid", "scale=1,3",
                 "--jobs", "2", "--compare-serial", "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "speed-up" in out and "identical to the serial run: True" in out
    assert (tmp_path / "parallel" / "table.md").is_file() and (tmp_path / "serial" / "table.md").is_file()
    assert (tmp_path / "parallel" / "summary.md").is_file()
    assert main(["sweep", fake_benchmark, "--grid", "scale"]) == 2


def test_timing_columns_are_recognised_by_name():
    timing = ["train time (s)", "train_s", "vi_s", "predict_s", "train_ratio", "steps/s", "wall",
              "s / rollout", "s / set", "ms_per_iter", "ratio", "ratio range"]
    numbers = ["timesteps", "mean return", "ctg_error", "success rate", "spearman", "seed",
               # simulated durations and ratios are results (kuka-impedance, allegro-decoding, mail-delivery-tables)
               "settle (s)", "contact_ratio", "first_switch_s", "person_let_go_s", "dt (s)"]
    assert all(parallel.is_timing_column(c) for c in timing)
    assert not any(parallel.is_timing_column(c) for c in numbers)
    # one metric per row (image-to-motion): the metric names the timing cells
    fit = {"metric": "fit time (s)", "value": 34.0, "sd": "", "n": 9361}
    error = {"metric": "test motion error", "value": 0.44, "sd": 0.23, "n": 2439}
    assert parallel.is_timing_cell(fit, "value") and not parallel.is_timing_cell(fit, "n")
    assert not parallel.is_timing_cell(error, "value")
    a = parallel.BenchmarkResult("t", [fit, error], ["metric", "value", "sd", "n"])
    b = parallel.BenchmarkResult("t", [{**fit, "value": 40.0}, error], ["metric", "value", "sd", "n"])
    c = parallel.BenchmarkResult("t", [fit, {**error, "value": 0.45}], ["metric", "value", "sd", "n"])
    assert parallel.same_numbers(a, b) and not parallel.same_numbers(a, c)


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_a_cell_failing_in_its_run_keeps_the_others_table(fake_benchmark, tmp_path, capsys, n_jobs):
    """One bad cell had discarded the whole sweep (and exited 2, as for a usage error)."""
    from iocgym.cli import main

    name = "iocgym_fake.checked"
    with pytest.raises(parallel.SweepCellsFailed, match=r"2 of 4 sweep cells failed.*RuntimeError: unlucky scale") as info:
        parallel.run_sweep(name, ["a"], [0, 1], {"scale": [2.0, 13.0]}, out=tmp_path / "api", n_jobs=n_jobs,
                           progress_bar=False, echo=False)
    result = info.value.result
    assert [(r["seed"], r["scale"], r["score"]) for r in result.rows] == [(0, 2.0, 2.0), (1, 2.0, 4.0)]
    assert len(info.value.failed) == 2 and any(n.startswith("FAILED a seed 0") for n in result.notes)
    assert "FAILED" in (tmp_path / "api" / "table.md").read_text()
    errors = sorted((tmp_path / "api" / "cells").rglob("error.txt"))
    assert len(errors) == 2 and "second line" in errors[0].read_text()  # the full traceback is kept
    assert main(["sweep", name, "--agents", "a", "--grid", "scale=2,13", "--quiet", "--out", str(tmp_path / "cli")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 of 2 sweep cells failed" in err
    # --compare-serial reports it the same way (it had escaped as a traceback)
    assert main(["sweep", name, "--agents", "a", "--grid", "scale=2,13", "--quiet", "--compare-serial",
                 "--jobs", "2", "--out", str(tmp_path / "cmp")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 of 2 sweep cells failed" in err


def test_an_unimportable_benchmark_module_is_a_usage_error(capsys):
    from iocgym.cli import main

    assert main(["sweep", "iocgym.no_such_benchmark", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no benchmark 'iocgym.no_such_benchmark'" in err


def test_a_resumed_sweep_runs_only_the_cells_that_did_not_finish(fake_benchmark, tmp_path, capsys):
    """Each finished cell records itself (cell.json); --resume reruns interrupted, failed and changed cells only."""
    import csv

    from iocgym.cli import main

    log = tmp_path / "runs.log"
    kw = dict(agents=["a", "bb"], seeds=[0, 1], settings={"scale": [2.0, 13.0]}, out=tmp_path / "s",
              options={"log": str(log)}, progress_bar=False, echo=False)
    with pytest.raises(parallel.SweepCellsFailed):
        parallel.run_sweep("iocgym_fake.counted", **kw)
    first = list(csv.DictReader((tmp_path / "s" / "table.csv").open()))
    assert len(log.read_text().splitlines()) == 8
    records = sorted((tmp_path / "s" / "cells").rglob(parallel.CELL_RECORD))
    assert len(records) == 4 and all("scale-2.0" in r.parent.name for r in records)  # failed cells record nothing
    # an interrupted cell: its folder holds a partial record (or none)
    interrupted = tmp_path / "s" / "cells" / "bb_seed1_scale-2.0" / parallel.CELL_RECORD
    interrupted.write_text(interrupted.read_text()[:40])
    log.write_text("")
    with pytest.raises(parallel.SweepCellsFailed):
        parallel.run_sweep("iocgym_fake.counted", resume=True, **kw)
    assert sorted(log.read_text().splitlines()) == ["a 0 13.0", "a 1 13.0", "bb 0 13.0", "bb 1 13.0", "bb 1 2.0"]
    again = list(csv.DictReader((tmp_path / "s" / "table.csv").open()))
    assert again == first  # the reused rows are the table of the first run, number for number
    assert "resumed: 3 cells of 8 reused" in (tmp_path / "s" / "table.md").read_text()
    # a changed option, or a sweep without resume, runs every cell again
    log.write_text("")
    changed = {**kw, "settings": {"scale": [2.0]}, "options": {"log": str(log), "extra": 1}}
    resumed = parallel.run_sweep("iocgym_fake.counted", resume=True, **changed)
    assert len(log.read_text().splitlines()) == 4 and not any("resumed" in n for n in resumed.notes)
    log.write_text("")
    parallel.run_sweep("iocgym_fake.counted", **{**changed, "options": {"log": str(log)}})
    assert len(log.read_text().splitlines()) == 4
    # options equal in Python but not in type, an agent registered anew, float32 rows: run again, never reused
    other = {**changed, "out": tmp_path / "t"}
    parallel.run_sweep("iocgym_fake.counted", **other)  # with extra=1
    for extra in ({"extra": True}, {"extra": 1.0}):
        log.write_text("")
        parallel.run_sweep("iocgym_fake.counted", resume=True, **{**other, "options": {**changed["options"], **extra}})
        assert len(log.read_text().splitlines()) == 4, extra
    log.write_text("")
    f32 = {**other, "options": {"log": str(log), "float32": True}}
    for _ in range(2):
        parallel.run_sweep("iocgym_fake.counted", resume=True, **f32)
    assert len(log.read_text().splitlines()) == 8  # no record: resumed, they ran again
    assert parallel._cell_key({"benchmark": "b", "agent": None, "seed": 0, "quick": True, "options": {"x": {1, 2}}}) is None
    # the command line: --resume, and not with --compare-serial
    log.write_text("")
    args = ["sweep", "iocgym_fake.counted", "--agents", "a,bb", "--seeds", "0,1", "--grid", "scale=2.0",
            "--set", f"log={log}", "--quiet", "--out", str(tmp_path / "s")]
    assert main(args + ["--resume"]) == 0 and log.read_text() == ""
    assert main(args + ["--resume", "--compare-serial"]) == 2
    assert "give one of them" in capsys.readouterr().err


def test_repeated_seeds_agents_or_values_and_an_address_without_ray_are_refused(fake_benchmark, tmp_path):
    for kwargs, match in [({"seeds": [0, 0]}, "seeds repeat 0"), ({"agents": ["a", "a"]}, "agents repeat 'a'"),
                          ({"settings": {"scale": [1.0, 1.0]}}, "scale values repeat 1.0"),
                          ({"address": "10.9.9.9:6379"}, "address is for the ray backend only")]:
        args = {"agents": ["a"], "seeds": [0], "settings": None, **kwargs}
        with pytest.raises(ValueError, match=match):
            parallel.run_sweep(fake_benchmark, out=tmp_path, progress_bar=False, echo=False, **args)
    assert not (tmp_path / "cells").exists()


def test_an_agent_registered_by_the_script_runs_in_parallel_cells(fake_benchmark, tmp_path):
    from iocgym.agents import register
    from iocgym.agents.registry import _REGISTRY

    class ScriptAgent:  # defined in the caller's script, unknown to a fresh worker process
        def __init__(self, scale=1.0):
            self.scale = scale

        def score(self, seed):
            return self.scale * (seed + 1)

    register("script-agent", ScriptAgent, description="registered by the test, not by a plug-in")
    try:
        res = parallel.run_sweep("iocgym_fake.makes", agents=["script-agent"], seeds=[0, 1, 2], n_jobs=2,
                                 out=tmp_path / "s", progress_bar=False, echo=False)
        assert [r["score"] for r in res.rows] == [2.0, 4.0, 6.0]
    finally:
        _REGISTRY.pop("script-agent", None)


def test_a_cell_whose_benchmark_reports_failed_agents_is_a_failed_cell(fake_benchmark, tmp_path):
    """A benchmark that caught an agent's failure (result.failed) had passed for a finished cell:
    cell.json written (so --resume reused it), no error.txt, exit 0."""
    with pytest.raises(parallel.SweepCellsFailed, match="1 of 2 sweep cells failed.*broken: RuntimeError: broke"):
        parallel.run_sweep("iocgym_fake.caught", ["ok", "broken"], [0], out=tmp_path, progress_bar=False, echo=False)
    cells = tmp_path / "cells"
    assert (cells / "broken_seed0_default" / "error.txt").is_file()
    assert not (cells / "broken_seed0_default" / parallel.CELL_RECORD).exists()
    assert (cells / "ok_seed0_default" / parallel.CELL_RECORD).is_file()


def test_grid_values_may_be_lists_given_as_json(fake_benchmark, tmp_path, capsys):
    from iocgym.cli import main

    assert main(["sweep", "iocgym_fake.caught", "--agents", "ok", "--grid", "sizes=[[1, 2], [5]]", "--quiet",
                 "--out", str(tmp_path)]) == 0
    table = (tmp_path / "table.csv").read_text().splitlines()
    assert [line.split(",")[-1] for line in table[1:]] == ["3.0", "5.0"]
    assert main(["sweep", "iocgym_fake.caught", "--grid", "sizes=[[1, 2], [5]", "--quiet",
                 "--out", str(tmp_path / "bad")]) == 2
    assert "not a JSON list" in capsys.readouterr().err


def test_jobs_without_units_warn_that_the_run_is_serial(fake_benchmark, tmp_path):
    import importlib

    from iocgym.benchmarks.common import BenchmarkConfig

    bench = importlib.import_module("iocgym_fake.bench")
    with pytest.warns(UserWarning, match="uses no --jobs workers, so it ran serially"):
        parallel.run_benchmark(bench, BenchmarkConfig(out=tmp_path / "b", agents=["a"], n_jobs=2))
    units = importlib.import_module("iocgym_fake.units")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a benchmark with units uses the workers: no warning
        parallel.run_benchmark(units, BenchmarkConfig(out=tmp_path / "u", n_jobs=2, progress=False))
