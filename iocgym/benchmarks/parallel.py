"""Scale-out: run benchmark sweeps (agents x seeds x settings) over processes or a Ray cluster.

Three backends run the same list of tasks and return results **in task order**, so a sweep's
table does not depend on the backend or on the number of workers:

- ``"serial"``: a plain loop in this process (the reference);
- ``"loky"``: joblib's loky process pool on this machine (``n_jobs`` workers; robust to
  torch/MuJoCo state because every worker is a fresh process);
- ``"ray"``: Ray tasks, on a local instance or on a cluster given by ``address``
  (``pip install iocgym[ray]``).

Every task carries its own seed (derived from the sweep's master seed by position, never from
worker identity or scheduling order), so a parallel run repeats the serial one number for number
apart from timing columns.

:func:`run_sweep` runs one benchmark per (agent, seed, setting) cell, each through the
benchmark's own ``run(config)`` with ``agents=[agent]``, and stacks the rows with ``seed`` and
the setting's keys as extra columns; ``iocgym sweep NAME ...`` is its command line.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import re
from pathlib import Path
from typing import Any, Callable, Sequence

from iocgym.benchmarks.common import BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note

BACKENDS = ("serial", "loky", "ray")
# durations and rates by name: "train time (s)", "wall", "train_s", "vi_s", "steps/s", and the
# time ratios of the thesis's training-time plots ("train_ratio")
_TIMING = re.compile(r"\btime\b|wall|seconds|\(s\)|speed|per second|/s\b|_s$|_ratio$", re.IGNORECASE)


def is_timing_column(name: str) -> bool:
    """Whether a table column holds a measured duration or rate (excluded from equality checks)."""
    return bool(_TIMING.search(name))


def _check_backend(backend: str, n_jobs: int) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    if int(n_jobs) < 1:
        raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    n_jobs: int = 1,
    backend: str | None = None,
    address: str | None = None,
    progress: bool = False,
    desc: str = "tasks",
) -> list[Any]:
    """``[fn(t) for t in tasks]`` on the chosen backend, results in task order.

    ``backend`` defaults to ``"serial"`` for ``n_jobs == 1`` and ``"loky"`` otherwise. ``fn`` must
    be importable by name (a module-level function) for the process backends.
    """
    backend = backend or ("serial" if int(n_jobs) == 1 else "loky")
    _check_backend(backend, n_jobs)
    tasks = list(tasks)
    if backend == "serial" or not tasks:
        from tqdm.auto import tqdm

        return [fn(t) for t in tqdm(tasks, desc=desc, disable=not progress, leave=False)]
    if backend == "loky":
        from joblib import Parallel, delayed

        return list(Parallel(n_jobs=int(n_jobs), backend="loky")(delayed(fn)(t) for t in tasks))
    return _run_ray(fn, tasks, int(n_jobs), address)


def _run_ray(fn: Callable[[Any], Any], tasks: list[Any], n_jobs: int, address: str | None) -> list[Any]:
    try:
        import ray
    except ImportError as exc:
        raise ValueError("the ray backend needs Ray: pip install 'iocgym[ray]'") from exc
    started_here = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        else:
            # a local instance on the loopback address: nothing leaves the machine
            ray.init(num_cpus=n_jobs, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
        started_here = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        return list(ray.get([remote.remote(t) for t in tasks]))
    finally:
        if started_here and not address:
            ray.shutdown()


def grid(settings: dict[str, Sequence[Any]] | None) -> list[dict[str, Any]]:
    """The Cartesian product of ``{key: [values...]}`` as a list of dicts (``[{}]`` for none)."""
    settings = settings or {}
    for key, values in settings.items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or len(values) == 0:
            raise ValueError(f"setting {key!r} needs a non-empty list of values, got {values!r}")
    keys = list(settings)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(settings[k] for k in keys))]


def _setting_tag(setting: dict[str, Any]) -> str:
    if not setting:
        return "default"
    return "_".join(f"{k}-{v}" for k, v in setting.items()).replace("/", "-").replace(" ", "")


def benchmark_module(name: str):
    """A benchmark by its name in BENCHMARKS, or by a dotted module path (a third-party benchmark)."""
    from importlib import import_module

    from iocgym.benchmarks import BENCHMARKS, get_benchmark

    if name in BENCHMARKS or "." not in name:
        return get_benchmark(name)
    module = import_module(name)
    if not callable(getattr(module, "run", None)):
        raise ValueError(f"module {name!r} defines no run(config): not a benchmark module")
    return module


def _run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """One benchmark run (in a worker): returns its columns and rows, its printout swallowed."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import iocgym  # noqa: F401  (registers environments in a fresh worker)

    module = benchmark_module(task["benchmark"])
    config = BenchmarkConfig(out=Path(task["out"]), quick=task["quick"], seed=task["seed"], agents=[task["agent"]],
                             progress=False, n_jobs=1, options=dict(task["options"]))
    with contextlib.redirect_stdout(io.StringIO()):
        result = module.run(config)
    return {"columns": list(result.columns), "rows": [dict(r) for r in result.rows]}


def run_sweep(
    benchmark: str,
    agents: Sequence[str],
    seeds: Sequence[int],
    settings: dict[str, Sequence[Any]] | None = None,
    out: str | Path = "results/sweep",
    quick: bool = False,
    options: dict[str, Any] | None = None,
    n_jobs: int = 1,
    backend: str | None = None,
    address: str | None = None,
    progress_bar: bool = True,
    echo: bool = True,
) -> BenchmarkResult:
    """Run ``benchmark`` once per (agent, seed, setting) and stack the tables.

    Args:
        benchmark: a name in :data:`iocgym.benchmarks.BENCHMARKS`, or the dotted path of a module
            that follows the benchmark-module convention (a third-party benchmark).
        agents: agent names (each cell runs one).
        seeds: master seeds (each cell's ``config.seed``).
        settings: ``{option: [values]}``; their product is swept, each passed as ``--set``.
        out: folder of the stacked table; each cell writes under ``out/cells/``.
        options: ``--set`` options common to every cell.
        n_jobs / backend / address: see :func:`run_tasks`.

    Returns:
        The stacked :class:`BenchmarkResult` (columns ``agent``, ``seed``, the setting keys, then
        the benchmark's); it is also written to ``out`` by :func:`finish`.
    """
    benchmark_module(benchmark)  # a ValueError lists the known names
    agents, seeds = list(agents), [int(s) for s in seeds]
    if not agents or not seeds:
        raise ValueError("a sweep needs at least one agent and one seed")
    out = Path(out)
    combos = grid(settings)
    tasks = []
    for setting in combos:
        for agent in agents:
            for seed in seeds:
                tag = f"{agent}_seed{seed}_{_setting_tag(setting)}"
                tasks.append({"benchmark": benchmark, "agent": agent, "seed": seed, "quick": quick,
                              "options": {**(options or {}), **setting}, "setting": setting,
                              "out": str(out / "cells" / tag)})
    with Timer() as t:
        results = run_tasks(_run_cell, tasks, n_jobs=n_jobs, backend=backend, address=address,
                            progress=progress_bar, desc=f"sweep {benchmark}")
    setting_keys = list((settings or {}).keys())
    columns = ["agent", "seed", *setting_keys]
    rows = []
    for task, res in zip(tasks, results):
        for c in res["columns"]:
            if c not in columns:
                columns.append(c)
        for row in res["rows"]:
            rows.append({"agent": task["agent"], "seed": task["seed"], **task["setting"], **row})
    notes = [f"{len(tasks)} runs of `iocgym bench {benchmark}{' --quick' if quick else ''}` "
             f"({len(agents)} agents x {len(seeds)} seeds x {len(combos)} settings), backend "
             f"{backend or ('serial' if n_jobs == 1 else 'loky')}, {n_jobs} worker(s), wall time {t.seconds:.1f} s; "
             f"{machine_note()}."]
    result = BenchmarkResult(f"sweep-{benchmark}", rows, columns, notes)
    result.wall_seconds = t.seconds  # type: ignore[attr-defined]
    return finish(result, out, echo=echo)


def same_numbers(a: BenchmarkResult, b: BenchmarkResult) -> bool:
    """Whether two sweep results agree on every non-timing cell (floats compared exactly, NaN == NaN)."""
    if a.columns != b.columns or len(a.rows) != len(b.rows):
        return False
    for ra, rb in zip(a.rows, b.rows):
        for c in a.columns:
            if is_timing_column(c):
                continue
            va, vb = ra.get(c), rb.get(c)
            if isinstance(va, float) and isinstance(vb, float) and va != va and vb != vb:
                continue
            if va != vb:
                return False
    return True


def compare_serial_parallel(benchmark: str, n_jobs: int = 2, backend: str = "loky", **kwargs: Any) -> dict[str, Any]:
    """Run the same sweep serially and on ``n_jobs`` workers; report the speed-up and equality."""
    out = Path(kwargs.pop("out", "results/sweep"))
    serial = run_sweep(benchmark, out=out / "serial", n_jobs=1, backend="serial", **kwargs)
    parallel = run_sweep(benchmark, out=out / "parallel", n_jobs=n_jobs, backend=backend, **kwargs)
    return {"serial_s": serial.wall_seconds, "parallel_s": parallel.wall_seconds,  # type: ignore[attr-defined]
            "speedup": serial.wall_seconds / parallel.wall_seconds,  # type: ignore[attr-defined]
            "identical": same_numbers(serial, parallel), "n_jobs": n_jobs, "backend": backend,
            "serial": serial, "parallel": parallel}
