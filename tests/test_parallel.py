"""Scale-out (iocgym.benchmarks.parallel): the same numbers from every backend, in task order."""

from __future__ import annotations

import sys
import textwrap
import time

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


@pytest.fixture
def fake_benchmark(tmp_path, monkeypatch):
    (tmp_path / "iocgym_fake").mkdir()
    (tmp_path / "iocgym_fake" / "__init__.py").write_text("")
    (tmp_path / "iocgym_fake" / "bench.py").write_text(FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    import os

    # for the worker processes (loky, Ray), in front of what was there
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=True)  # workers started earlier did not see PYTHONPATH
    yield "iocgym_fake.bench"
    sys.modules.pop("iocgym_fake.bench", None)
    sys.modules.pop("iocgym_fake", None)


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


def test_ray_backend_matches_serial(fake_benchmark, tmp_path):
    pytest.importorskip("ray")
    kw = dict(agents=["a", "bb"], seeds=[0, 1], progress_bar=False, echo=False)
    serial = parallel.run_sweep(fake_benchmark, out=tmp_path / "s", n_jobs=1, **kw)
    on_ray = parallel.run_sweep(fake_benchmark, out=tmp_path / "r", n_jobs=2, backend="ray", **kw)
    assert parallel.same_numbers(serial, on_ray)


def test_sweep_command_line(fake_benchmark, tmp_path, capsys):
    from iocgym.cli import main

    assert main(["sweep", fake_benchmark, "--agents", "a,bb", "--seeds", "0,1", "--grid", "scale=1,3",
                 "--jobs", "2", "--compare-serial", "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "speed-up" in out and "identical to the serial run: True" in out
    assert (tmp_path / "parallel" / "table.md").is_file() and (tmp_path / "serial" / "table.md").is_file()
    assert main(["sweep", fake_benchmark, "--grid", "scale"]) == 2


def test_timing_columns_are_recognised_by_name():
    timing = ["train time (s)", "train_s", "vi_s", "predict_s", "train_ratio", "steps/s", "wall"]
    numbers = ["timesteps", "mean return", "ctg_error", "success rate", "spearman", "seed"]
    assert all(parallel.is_timing_column(c) for c in timing)
    assert not any(parallel.is_timing_column(c) for c in numbers)
