"""Shared plumbing of the benchmarks: configuration, result tables, progress bars, timing."""

from __future__ import annotations

import csv
import io
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
from tqdm.auto import tqdm

from iocgym.core import checks
from iocgym.datasets._home import json_default, write_bytes_atomic  # noqa: F401  (json_default: re-exported)


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (95 % by default) of a binomial proportion ``k / n``; NaNs for ``n = 0``.
    ``k`` and ``n`` are counts with ``0 <= k <= n`` (anything else is a ValueError)."""
    n = checks.integer("n (trials)", n, 0)
    k = checks.integer("k (successes)", k, 0)
    if k > n:
        raise ValueError(f"k (successes) must be <= n (trials), got k = {k} and n = {n}")
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / den
    return max(0.0, float(c - h)), min(1.0, float(c + h))


def welch_interval(a: Any, b: Any, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean(a) - mean(b), lower, upper)``: Welch's t interval for the difference of two means.

    For independent samples with unequal variances (e.g. the final costs of two sets of CEM
    runs): standard error ``sqrt(s_a^2 / n_a + s_b^2 / n_b)``, Welch-Satterthwaite degrees of
    freedom, the two-sided Student-t quantile. Both samples constant: the interval is the point.
    """
    from scipy import stats

    a, b = np.asarray(a, dtype=float).reshape(-1), np.asarray(b, dtype=float).reshape(-1)
    if a.size < 2 or b.size < 2 or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError(f"a and b need at least 2 finite values each, got {a.size} and {b.size}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    diff = float(a.mean() - b.mean())
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    if va + vb == 0:
        return diff, diff, diff
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    half = float(stats.t.ppf(0.5 + level / 2, df) * np.sqrt(va + vb))
    return diff, diff - half, diff + half


def group_bootstrap_interval(hits: Any, groups: Any, strata: Any = None, seed: int = 0, n_boot: int = 2000,
                             level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of a success rate under a bootstrap that resamples whole groups.

    ``hits`` (0/1 per sample) and ``groups`` (a label per sample: its writer, the original an
    augmented copy came from) are resampled group by group, with replacement, within each of
    ``strata`` (e.g. the real and the generated side of a two-sample test) when given; the rate is
    the pooled hits over the pooled samples of each draw. Samples of one group move together, so
    the interval reflects their correlation, which a binomial (Wilson) interval over samples
    ignores. With few groups the interval is itself rough; a stratum with a single group adds no
    spread, and when no stratum has 2 groups there is no interval (``(nan, nan)``).
    """
    hits = np.asarray(hits, dtype=float)
    groups = np.asarray(groups)
    if hits.ndim != 1 or groups.shape != hits.shape or hits.size == 0:
        raise ValueError(f"hits and groups must be non-empty 1-D arrays of one length, got {hits.shape} and {groups.shape}")
    if isinstance(n_boot, bool) or int(n_boot) != n_boot or n_boot < 1 or not 0.0 < level < 1.0:
        raise ValueError(f"n_boot must be a positive integer and level in (0, 1), got {n_boot!r} and {level!r}")
    strata = np.zeros(len(hits), int) if strata is None else np.asarray(strata)
    if strata.shape != hits.shape:
        raise ValueError(f"strata must have one label per sample, got shape {strata.shape} for {hits.shape}")
    _, stratum_code = np.unique(strata, return_inverse=True)
    _, group_code = np.unique(groups, return_inverse=True)
    pairs, inverse = np.unique(np.stack([stratum_code, group_code], axis=1), axis=0, return_inverse=True)
    inverse = np.ravel(inverse)
    members = [np.flatnonzero(pairs[:, 0] == s) for s in np.unique(pairs[:, 0])]
    if max(len(m) for m in members) < 2:  # nothing to resample: no interval rather than a point
        return float("nan"), float("nan")
    total = np.bincount(inverse, weights=hits, minlength=len(pairs))
    sizes = np.bincount(inverse, minlength=len(pairs)).astype(float)
    rng = np.random.default_rng([seed, 8])
    rates = np.empty(int(n_boot))
    for b in range(int(n_boot)):
        draw = np.concatenate([rng.choice(m, size=len(m), replace=True) for m in members])
        rates[b] = total[draw].sum() / sizes[draw].sum()
    tail = 100 * (1 - level) / 2
    return float(np.percentile(rates, tail)), float(np.percentile(rates, 100 - tail))


@dataclass
class BenchmarkConfig:
    """What ``iocgym bench NAME`` passes to a benchmark's ``run``.

    Attributes:
        out: the output folder (a str or Path, stored as a Path; ``iocgym bench NAME`` passes
            ``results/NAME`` unless ``--out``); created by :func:`finish`.
        quick: the CI size (a benchmark states in its table what ``quick`` shrinks).
        seed: the master seed; every random draw derives from it.
        agents: agent names to run, or ``None`` for the benchmark's defaults.
        progress: show tqdm progress bars.
        n_jobs: worker processes for benchmarks that parallelize (1 = serial, -1 = one per core;
            stored as the core count).
        options: benchmark-specific ``--set key=value`` overrides.
        dry_run: only check the configuration. ``run`` then checks the whole configuration
            (options, agents, seeds, ...) exactly as a real run would, raising the same
            ``ValueError`` for a mistake, and returns ``None`` before any work: no data loaded
            beyond what the checks need, no files or folders written (not even ``out``), no
            training. Only benchmark modules that set ``SUPPORTS_DRY_RUN = True`` honour it
            (:mod:`iocgym.benchmarks`); :func:`iocgym.benchmarks.parallel.run_sweep` uses it to
            refuse a bad grid value before any cell runs.

    Raises:
        ValueError: a negative or non-integer ``seed`` (numpy seeds are non-negative), an
            ``n_jobs`` other than -1 or a positive integer, or a ``dry_run`` that is not a bool.
    """

    out: Path
    quick: bool = False
    seed: int = 0
    agents: list[str] | None = None
    progress: bool = True
    n_jobs: int = 1
    options: dict[str, Any] = field(default_factory=dict)
    dry_run: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.out, (str, os.PathLike)) or not str(self.out):
            raise ValueError(f"out must be a folder path (str or Path), got {self.out!r}")
        self.out = Path(self.out)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if isinstance(self.n_jobs, bool) or not isinstance(self.n_jobs, (int, np.integer)) or not (
                self.n_jobs == -1 or self.n_jobs >= 1):
            raise ValueError(f"n_jobs must be a positive integer or -1 (one per core), got {self.n_jobs!r}")
        if not isinstance(self.dry_run, (bool, np.bool_)):
            raise ValueError(f"dry_run must be True or False, got {self.dry_run!r}")
        self.seed = int(self.seed)
        self.dry_run = bool(self.dry_run)
        self.n_jobs = (os.cpu_count() or 1) if self.n_jobs == -1 else int(self.n_jobs)


_TRUE, _FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")
_NONE = ("none", "null", "off")


def typed_options(benchmark: str, options: Mapping[str, Any], schema: Mapping[str, Any],
                  nullable: Iterable[str] = ()) -> dict[str, Any]:
    """``--set`` options checked and converted to the types their benchmark reads them as.

    ``schema`` maps an option to its type (``int``, ``float``, ``bool`` or ``str``) or to its
    default value, whose type is then the option's (``None``, lists and other defaults are left
    unchecked). An ``int`` option takes an integral number, a ``float`` option a finite number (a
    string that spells one, ``"0.95"``, is read as it), a
    ``bool`` option ``true/false`` (also ``yes/no``, ``on/off``, ``1/0``); a ``str`` option gets
    ``str(value)``, so ``--set chars=2`` reads as ``"2"``. Options in ``nullable`` also take
    ``None`` (JSON ``null``) or the strings ``none``/``null``/``off``, returned as ``None``. Options
    not in ``schema`` pass unchanged (the benchmark rejects unknown names itself). Range checks stay
    with each benchmark; this catches what would otherwise surface as ``int('abc')`` or a
    ``TypeError`` deep inside a run.

    Raises:
        ValueError: naming the option, the expected type and the value given.
    """
    out = dict(options)
    nullable = set(nullable)
    for key, value in options.items():
        if key not in schema:
            continue
        kind = schema[key] if isinstance(schema[key], type) else type(schema[key])
        if key in nullable and (value is None or (isinstance(value, str) and value.lower() in _NONE)):
            out[key] = None
        elif kind is bool:
            out[key] = _as_bool(benchmark, key, value)
        elif kind in (int, float):
            # "0.95" from Python reads as the CLI's --set discount=0.95 does; "abc" is still refused
            out[key] = _as_number(benchmark, key, _number_text(value) if isinstance(value, str) else value,
                                  integer=kind is int)
        elif kind is str:
            if isinstance(value, (list, tuple)):
                value = ",".join(str(v) for v in value)
            out[key] = str(value)
    return out


def refuse_agents(benchmark: str, config: BenchmarkConfig, reason: str) -> None:
    """For a benchmark that runs no agents: a ValueError if ``config.agents`` names any.

    ``reason`` says what the benchmark does instead, e.g. ``"it times every registered
    environment"``; the message reads ``"env-speed takes no agents (it times every registered
    environment); got ['svr']"``. ``None`` and ``[]`` pass.
    """
    if config.agents:
        raise ValueError(f"{benchmark} takes no agents ({reason}); got {list(config.agents)}")


def number_list(benchmark: str, key: str, value: Any, integer: bool = False) -> list[int] | list[float]:
    """A list option given as a JSON list, one number, or ``"5,10,20"``, checked item by item."""
    items = value.split(",") if isinstance(value, str) else value if isinstance(value, (list, tuple)) else [value]
    return [_as_number(benchmark, key, _number_text(item) if isinstance(item, str) else item, integer)
            for item in items]


def split_agent_options(options: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``--set`` options split into the benchmark's own and the agents' (``agent.KEY=VALUE``:
    keyword ``KEY`` of every agent the run makes, e.g. a plug-in's hyperparameter to sweep with
    ``iocgym sweep NAME --grid agent.KEY=V1,V2``)."""
    own = {k: v for k, v in options.items() if not k.startswith("agent.")}
    agent = {k[len("agent."):]: v for k, v in options.items() if k.startswith("agent.")}
    if "" in agent:
        raise ValueError("agent. options need a keyword: agent.KEY=VALUE")
    reserved = sorted({"quick", "name"} & set(agent))
    if reserved:
        raise ValueError(f"agent.{reserved[0]} is not an agent keyword the run can set (quick is --quick; the agent's "
                         "name is --agents)")
    return own, agent


def check_agent_options(name: str, quick: bool, agent_kw: Mapping[str, Any], **kwargs: Any) -> None:
    """Make agent ``name`` with the run's keywords and ``agent_kw`` (a keyword it does not take is
    the registry's ValueError) and check its hyperparameters where it can (``_validate_params``),
    so a bad ``agent.KEY`` fails before any work."""
    from iocgym.agents import make

    agent = make(name, quick=quick, **{**kwargs, **agent_kw})
    if agent_kw:
        validate_agent(agent)


def validate_agent(agent: Any) -> None:
    """Run an iocgym agent's own check of its hyperparameters (``_validate_params``, ``_validate``
    or ``_check``, whichever it defines without arguments), which its ``fit`` would run, so a bad
    value fails before any work. Hooks not defined by iocgym (a plug-in's, scikit-learn's
    ``BaseEstimator._validate_params``) are left alone."""
    import inspect

    for hook in ("_validate_params", "_validate", "_check"):
        method = getattr(agent, hook, None)
        func = getattr(method, "__func__", None)
        if func is None or not getattr(func, "__module__", "").startswith("iocgym."):
            continue
        try:
            takes_nothing = not any(p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                                    for p in inspect.signature(method).parameters.values())
        except (TypeError, ValueError):
            takes_nothing = False
        if takes_nothing:
            method()
            return


def name_list(benchmark: str, key: str, value: Any, example: str) -> list[str]:
    """A list option of names, ``"a,b"`` or a JSON list: items stripped of spaces, at least one,
    none repeated (a repeat would only duplicate rows); ``example`` shows a valid value in the
    message."""
    items = value if isinstance(value, (list, tuple)) else str(value).split(",")
    names = [str(item).strip() for item in items if str(item).strip()]
    if not names:
        raise ValueError(f"{benchmark} option {key} needs at least one name (a comma list, e.g. {example}), got {value!r}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"{benchmark} option {key} repeats {', '.join(repeated)}: give each once")
    return names


def distinct_numbers(benchmark: str, key: str, values: list) -> list:
    """``values`` (a :func:`number_list`) if no number repeats, else a ValueError (a repeat would
    only duplicate rows)."""
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise ValueError(f"{benchmark} option {key} repeats {', '.join(f'{v:g}' for v in repeated)}: give each once")
    return values


def _number_text(text: str) -> float | str:
    """``float(text)`` for a finite number written out, else ``text`` itself (which is then refused)."""
    try:
        value = float(text)
    except ValueError:
        return text
    return value if np.isfinite(value) else text


def _as_bool(benchmark: str, key: str, value: Any) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    text = str(value).lower()
    if isinstance(value, (str, int, np.integer)) and text in _TRUE + _FALSE:
        return text in _TRUE
    raise ValueError(f"{benchmark} option {key} must be true or false, got {value!r}")


def _as_number(benchmark: str, key: str, value: Any, integer: bool) -> int | float:
    if integer:
        return checks.integer(f"{benchmark} option {key}", value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{benchmark} option {key} must be a finite number, got {value!r}")
    return checks.finite_float(f"{benchmark} option {key}", value)  # a huge int is a float, or an error


@dataclass
class BenchmarkResult:
    """Rows of the benchmark's table plus the files it wrote.

    ``failed`` names the agents whose calls raised or returned something unusable, one line each
    (``"NAME: what failed"``): the benchmark kept the other agents' rows and noted the failure under
    the table, and ``iocgym bench`` then exits with code 1 (``iocgym sweep`` counts the cell as
    failed), so a broken agent never passes for a finished run.
    """

    name: str
    rows: list[dict[str, Any]]
    columns: list[str]
    notes: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    tracebacks: list[str] = field(default_factory=list)  # of the failures, for a sweep cell's error.txt

    def markdown(self) -> str:
        return markdown_table(self.rows, self.columns, self.notes)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if value != value:  # NaN
            return "n/a"
        if value == 0 or 1e-3 <= abs(value) < 1e5:
            return f"{value:.4g}"
        return f"{value:.3e}"
    return str(value)


def _cell(value: Any) -> str:
    """``value`` as one Markdown table cell: a ``|`` in it (``max |z| (mm)``) would end the cell."""
    return _fmt(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str], notes: Iterable[str] = ()) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` over ``columns``, notes below it."""
    lines = ["| " + " | ".join(_cell(c) for c in columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(_cell(row.get(c, "")) for c in columns) + " |")
    notes = list(notes)
    if notes:
        lines.append("")
        lines.extend(f"- {n}" for n in notes)
    return "\n".join(lines) + "\n"


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and an atomic rename."""
    write_bytes_atomic(path, text.encode("utf-8"))


def atomic_write_csv(path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> None:
    """Write ``rows`` as CSV with the header ``columns`` (missing keys empty, extra keys dropped), atomically."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: row.get(c, "") for c in columns})
    atomic_write_text(path, buf.getvalue())


def finish(result: BenchmarkResult, out: Path, echo: bool = True) -> BenchmarkResult:
    """Write ``table.md`` and ``table.csv`` under ``out`` and print the Markdown table."""
    out.mkdir(parents=True, exist_ok=True)
    text = result.markdown()
    atomic_write_text(out / "table.md", text)
    atomic_write_csv(out / "table.csv", result.rows, result.columns)
    result.files[:0] = [out / "table.md", out / "table.csv"]
    if echo:
        print(text)
        for f in result.files[2:]:
            print(f"wrote {f}")
    return result


def progress(iterable: Iterable, config: BenchmarkConfig, desc: str, total: int | None = None) -> Iterator:
    """A tqdm progress bar over ``iterable`` when ``config.progress`` is set."""
    return iter(tqdm(iterable, desc=desc, total=total, disable=not config.progress, leave=False))


class Timer:
    """``with Timer() as t: ...`` then ``t.seconds`` (wall clock, perf_counter)."""

    def __enter__(self) -> "Timer":
        self._start = time.perf_counter()
        self.seconds = float("nan")
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.perf_counter() - self._start


def machine_note() -> str:
    """One line naming the machine the numbers were measured on, with its load when the line is written.

    The load averages (1 / 5 / 15 min, where the OS has them) include the run itself: on an otherwise
    idle machine they stay near the number of cores the run keeps busy; well above the core count,
    other jobs shared the cores and the wall times are inflated.
    """
    import platform

    note = f"measured on {platform.machine()} {platform.system()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    try:
        load = os.getloadavg()
    except (AttributeError, OSError):  # not on every OS
        return note
    return note + f", load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min, this run included)"
