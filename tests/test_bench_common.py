"""Shared benchmark plumbing (iocgym.benchmarks.common): typed ``--set`` options."""

import math
import re

import numpy as np
import pytest

from iocgym.benchmarks.common import number_list, typed_options

SCHEMA = {"n": 10, "rate": 0.5, "gif": True, "name": "plan", "grid": [1, 2], "k": float}


def test_typed_options_convert_to_the_defaults_types():
    got = typed_options("demo", {"n": 4.0, "rate": 2, "gif": "false", "name": 3, "grid": "x", "k": np.int64(7),
                                 "other": "kept"}, SCHEMA)
    assert got == {"n": 4, "rate": 2.0, "gif": False, "name": "3", "grid": "x", "k": 7.0, "other": "kept"}
    assert type(got["n"]) is int and type(got["rate"]) is float and type(got["k"]) is float
    assert typed_options("demo", {"gif": "Yes"}, SCHEMA)["gif"] is True
    assert typed_options("demo", {"gif": 0}, SCHEMA)["gif"] is False
    assert typed_options("demo", {"name": ["a", "b"]}, SCHEMA)["name"] == "a,b"
    # numbers spelled as strings (Python callers) read as the CLI's --set values do
    assert typed_options("demo", {"rate": "0.95", "n": "3", "k": "2e-3"}, SCHEMA) == {"rate": 0.95, "n": 3, "k": 0.002}


@pytest.mark.parametrize("key, value, expected", [
    ("n", "abc", "demo option n must be an integer, got 'abc'"),
    ("n", 2.5, "demo option n must be an integer, got 2.5"),
    ("n", float("nan"), "demo option n must be an integer, got nan"),
    ("n", True, "demo option n must be an integer, got True"),
    ("rate", "abc", "demo option rate must be a finite number, got 'abc'"),
    ("rate", "inf", "demo option rate must be a finite number, got 'inf'"),
    ("n", "2.5", "demo option n must be an integer, got 2.5"),
    ("rate", math.inf, "demo option rate must be a finite number, got inf"),
    ("rate", None, "demo option rate must be a finite number, got None"),
    ("gif", "maybe", "demo option gif must be true or false, got 'maybe'"),
    ("gif", 2, "demo option gif must be true or false, got 2"),
])
def test_typed_options_name_the_option_and_the_value(key, value, expected):
    options = {key: value}
    with pytest.raises(ValueError) as err:
        typed_options("demo", options, SCHEMA)
    assert str(err.value) == expected
    assert options == {key: value}  # the caller's dict is untouched


def test_nullable_options_take_none():
    assert typed_options("demo", {"rate": "None"}, SCHEMA, nullable=["rate"]) == {"rate": None}
    assert typed_options("demo", {"rate": None}, SCHEMA, nullable=["rate"]) == {"rate": None}
    with pytest.raises(ValueError, match="rate must be a finite number"):
        typed_options("demo", {"rate": "none"}, SCHEMA)


def test_number_list_reads_lists_strings_and_scalars():
    assert number_list("demo", "grid", "5, 10,20", integer=True) == [5, 10, 20]
    assert number_list("demo", "grid", [0.25, "0.5"]) == [0.25, 0.5]
    assert number_list("demo", "grid", 3) == [3.0]
    for bad in ("5,x", "1,nan", [1, None]):
        with pytest.raises(ValueError, match="demo option grid must be"):
            number_list("demo", "grid", bad, integer=True)


def test_markdown_cells_escape_pipes_so_every_row_keeps_its_columns():
    from iocgym.benchmarks.common import markdown_table

    text = markdown_table([{"metric": "max |z| (mm)", "value": 1.5, "note": "two\nlines"}], ["metric", "value", "note"])
    header, _, row = text.splitlines()[:3]
    unescaped = lambda line: len(re.findall(r"(?<!\\)\|", line))  # noqa: E731
    assert unescaped(row) == unescaped(header) == 4
    assert row == r"| max \|z\| (mm) | 1.5 | two lines |"


def test_group_bootstrap_interval_counts_groups_not_samples():
    from iocgym.benchmarks.common import group_bootstrap_interval, wilson_interval

    rng = np.random.default_rng(3)
    hits = rng.random(3000) < 0.8  # independent samples, one group each: close to the normal interval
    lo, hi = group_bootstrap_interval(hits, np.arange(3000), seed=0)
    half = 1.959964 * np.sqrt(hits.mean() * (1 - hits.mean()) / 3000)
    assert lo == pytest.approx(hits.mean() - half, abs=0.004) and hi == pytest.approx(hits.mean() + half, abs=0.004)
    # 20 originals of 50 copies each, every copy of an original sharing its outcome: the effective
    # sample is 20, and the interval is about that of 20 independent draws (Wilson's over 1000 is far narrower)
    groups = np.repeat(np.arange(20), 50)
    hits = np.repeat(rng.random(20) < 0.5, 50)
    lo, hi = group_bootstrap_interval(hits, groups, seed=0)
    p = hits.mean()
    assert hi - lo == pytest.approx(2 * 1.959964 * np.sqrt(p * (1 - p) / 20), rel=0.25)
    wlo, whi = wilson_interval(int(hits.sum()), 1000)
    assert whi - wlo < 0.3 * (hi - lo)
    # strata are resampled apart: one stratum all hits, the other all misses, keep the rate fixed
    lo, hi = group_bootstrap_interval(np.r_[np.ones(10), np.zeros(10)], np.arange(20), strata=np.repeat([0, 1], 10))
    assert lo == hi == 0.5
    with pytest.raises(ValueError, match="one length"):
        group_bootstrap_interval(np.ones(3), np.arange(4))


def test_welch_interval_matches_scipy_and_the_normal_limit():
    from scipy import stats

    from iocgym.benchmarks.common import welch_interval

    rng = np.random.default_rng(5)
    a, b = rng.normal(1.0, 2.0, 7), rng.normal(0.0, 0.5, 4)
    diff, lo, hi = welch_interval(a, b, level=0.9)
    ref = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.9)
    assert diff == pytest.approx(a.mean() - b.mean())
    assert (lo, hi) == (pytest.approx(ref.low), pytest.approx(ref.high))
    # many runs: the t quantile tends to the normal one
    a, b = rng.normal(0, 1, 20000), rng.normal(0, 3, 20000)
    diff, lo, hi = welch_interval(a, b)
    assert hi - diff == pytest.approx(1.959964 * np.sqrt(a.var(ddof=1) / 2e4 + b.var(ddof=1) / 2e4), rel=1e-3)
    assert welch_interval([2.0, 2.0], [1.0, 1.0, 1.0]) == (1.0, 1.0, 1.0)  # no spread: the point
    for bad in (([1.0], [1.0, 2.0]), ([1.0, np.nan], [1.0, 2.0])):
        with pytest.raises(ValueError, match="at least 2 finite"):
            welch_interval(*bad)
    with pytest.raises(ValueError, match="level"):
        welch_interval([1.0, 2.0], [1.0, 2.0], level=1.0)


def test_group_bootstrap_edge_cases():
    from iocgym.benchmarks.common import group_bootstrap_interval

    lo, hi = group_bootstrap_interval(np.ones(5), np.zeros(5))  # one group: no interval
    assert np.isnan(lo) and np.isnan(hi)
    # labels with the old key separator in them stay apart
    lo, hi = group_bootstrap_interval(np.r_[np.ones(10), np.zeros(10)], np.arange(20), strata=np.repeat(["a|b", "a"], 10))
    assert lo == hi == 0.5
    with pytest.raises(ValueError, match="n_boot"):
        group_bootstrap_interval(np.ones(4), np.arange(4), n_boot=0)
    # one group in every stratum: nothing to resample, so no interval (it had been a zero-width one)
    lo, hi = group_bootstrap_interval([1, 0, 1, 1], ["a", "a", "b", "b"], strata=[0, 0, 1, 1])
    assert np.isnan(lo) and np.isnan(hi)


def test_wilson_interval_refuses_impossible_counts():
    from scipy.stats import binomtest

    from iocgym.benchmarks.common import wilson_interval

    for k, n in ((0, 7), (3, 7), (7, 7)):
        ref = binomtest(k, n).proportion_ci(method="wilson")
        np.testing.assert_allclose(wilson_interval(k, n), (ref.low, ref.high), atol=1e-8)
    assert all(np.isnan(wilson_interval(0, 0)))
    for k, n, match in ((5, 3, "k \\(successes\\) must be <= n"), (-1, 3, "k \\(successes\\) must be an integer >= 0"),
                        (2.5, 4, "k \\(successes\\) must be an integer"), (1, -2, "n \\(trials\\) must be an integer >= 0")):
        with pytest.raises(ValueError, match=match):
            wilson_interval(k, n)


def test_an_unimportable_plugin_agent_is_a_problem_not_a_crash():
    from iocgym.agents import register
    from iocgym.agents.registry import _REGISTRY
    from iocgym.benchmarks import agent_problem, get_benchmark

    register("broken-policy", "no_such_pkg_xyz.mod:Agent", protocols=("Policy",), source="a-broken-plugin")
    try:
        for name in ("kuka-impedance", "sb3", "mail-delivery"):
            problem = agent_problem(get_benchmark(name), "broken-policy")
            assert problem and "broken-policy" in problem, (name, problem)
        assert agent_problem(get_benchmark("kuka-impedance"), "constant-high") is None
    finally:
        _REGISTRY.pop("broken-policy", None)


def test_machine_note_gives_the_load_it_was_measured_under():
    import os

    from iocgym.benchmarks.common import machine_note

    note = machine_note()
    assert f"{os.cpu_count()} cores" in note
    if hasattr(os, "getloadavg"):
        loads = note.split("load average ")[1].split(" (")[0].split(" / ")
        assert len(loads) == 3 and all(float(x) >= 0 for x in loads)


def test_benchmark_config_takes_a_str_folder_and_refuses_other_outs():
    from pathlib import Path

    from iocgym.benchmarks.common import BenchmarkConfig

    assert BenchmarkConfig(out="results/x").out == Path("results/x")
    for bad in (None, 3, ""):
        with pytest.raises(ValueError, match="out must be a folder path"):
            BenchmarkConfig(out=bad)


def test_name_list_strips_and_refuses_empty_and_repeated_items():
    from iocgym.benchmarks.common import distinct_numbers, name_list

    assert name_list("b", "k", " a, b ,c", "a,b") == ["a", "b", "c"]
    assert name_list("b", "k", ["x", " y"], "a,b") == ["x", "y"]
    for bad in ("", ",", " , "):
        with pytest.raises(ValueError, match=r"b option k needs at least one name \(a comma list, e.g. a,b\)"):
            name_list("b", "k", bad, "a,b")
    with pytest.raises(ValueError, match="b option k repeats a: give each once"):
        name_list("b", "k", "a,b, a", "a,b")
    assert distinct_numbers("b", "k", [1, 2.5]) == [1, 2.5]
    with pytest.raises(ValueError, match="b option k repeats 2.5: give each once"):
        distinct_numbers("b", "k", [2.5, 1, 2.5])
