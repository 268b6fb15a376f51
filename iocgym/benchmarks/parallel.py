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
the setting's keys as extra columns; ``iocgym sweep NAME ...`` is its command line. Before the
first cell runs, every (agent, setting) cell of a benchmark with ``SUPPORTS_DRY_RUN`` is
dry-run (:func:`precheck`), so a bad grid value fails at once with its option's error. Without
agents, :func:`sweep_agents` gives the cells: one per default agent, or one run of the
benchmark's defaults for a benchmark that has no agents. A cell that finishes records its
configuration and rows in ``cells/<cell>/cell.json`` (a folder without it is an interrupted or
failed cell), so ``run_sweep(..., resume=True)`` (``iocgym sweep ... --resume``) reruns only the
cells a stopped sweep did not finish.

:func:`run_benchmark` runs *one* benchmark with its work units on a backend: a benchmark that
distributes its work through :func:`run_tasks` (``sb3``: one unit per (environment, agent);
``kuka-impedance``: one per (letter, agent); ``handwriting-synthesis``: per label) has those
calls run on the backend chosen by ``iocgym bench NAME --backend loky|ray [--address ...]``,
through :func:`backend_scope`, and writes the same table as the serial run. Such a module says
what its units are in ``PARALLEL_UNITS``. A benchmark that calls no :func:`run_tasks` runs
serially with a warning that points to ``iocgym sweep``.

Ray: a local instance (``ray.init(num_cpus=n_jobs, include_dashboard=False)`` on 127.0.0.1)
when no address is given, started once per :func:`backend_scope` and shut down after it; with
``address`` (``"auto"``, ``"HOST:6379"``, or ``"ray://HOST:10001"`` for Ray Client, which needs
``ray[client]``) the cluster's workers must have iocgym installed at the same version.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, _fmt, atomic_write_csv,
                                      atomic_write_text, finish, json_default, machine_note,
                                      markdown_table)

BACKENDS = ("serial", "loky", "ray")
# durations and rates by name: "train time (s)", "wall", "train_s", "vi_s", "steps/s", and the
# time ratios of the thesis's training-time plots ("train_ratio")
# also "s / rollout" (seconds per unit), latencies, "ms_per_iter", and env-speed's speed "ratio"
_TIMING = re.compile(r"\btime\b|wall|seconds|\(s\)|speed|per second|/s\b|_s$|_ratio$|^s / |latency|ms_per|\(ms\)|^ratio\b",
                     re.IGNORECASE)
# ... but durations in simulated time (a settling time, when the robot switched or the person let
# go, the control period) and the contact ratio are results of the run, compared like any other
_SIMULATED = re.compile(r"settle|switch|let_go|^dt\b|contact", re.IGNORECASE)
# tables with one metric per row (image-to-motion): the metric's name says what its cells hold
_METRIC_COLUMN, _METRIC_CELLS = "metric", ("value", "sd")


def is_timing_column(name: str) -> bool:
    """Whether a table column holds a measured wall-clock duration or rate (excluded from equality
    checks and summarized by its median)."""
    return bool(_TIMING.search(name)) and not _SIMULATED.search(name)


def is_timing_cell(row: dict[str, Any], column: str) -> bool:
    """:func:`is_timing_column`, or a ``value`` / ``sd`` cell of a row whose ``metric`` is a timing
    (``"fit time (s)"``, ``"latency (ms/sample)"``)."""
    if is_timing_column(column):
        return True
    metric = row.get(_METRIC_COLUMN)
    return column in _METRIC_CELLS and isinstance(metric, str) and is_timing_column(metric)


def _check_address(backend: str | None, address: str | None) -> None:
    if address and backend != "ray":
        raise ValueError(f"an address is for the ray backend only (got backend {backend or 'none'!r})")


def _check_backend(backend: str, n_jobs: int) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    if int(n_jobs) < 1:
        raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")


class _Scope:
    """The backend that :func:`run_tasks` calls without an explicit ``backend`` use."""

    def __init__(self, backend: str, address: str | None, n_jobs: int | None) -> None:
        self.backend, self.address, self.n_jobs = backend, address, n_jobs
        self.calls = 0
        self.ray_started = False


_SCOPES: list[_Scope] = []


@contextlib.contextmanager
def backend_scope(backend: str, address: str | None = None, n_jobs: int | None = None) -> Iterator[_Scope]:
    """Within the block, :func:`run_tasks` calls that name no backend run on ``backend``.

    ``n_jobs`` (if given) overrides the callers' worker count (loky processes, local Ray CPUs).
    For ``"ray"`` the instance is started once on entry (local, or connected to ``address``) and
    shut down on exit if it was started here, so several ``run_tasks`` calls share it. The
    yielded object counts the ``run_tasks`` calls made inside (``.calls``).
    """
    if n_jobs is not None and int(n_jobs) < 1:
        raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")
    _check_backend(backend, n_jobs or 1)
    _check_address(backend, address)
    scope = _Scope(backend, address, None if n_jobs is None else int(n_jobs))
    if backend == "ray":
        scope.ray_started = _ray_init(int(n_jobs or 1), address)
    _SCOPES.append(scope)
    try:
        yield scope
    finally:
        _SCOPES.remove(scope)
        if scope.ray_started:
            _ray_shutdown()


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

    ``backend`` defaults to the enclosing :func:`backend_scope`'s (with its ``address`` and, if
    it set one, its ``n_jobs``), else to ``"serial"`` for ``n_jobs == 1`` and ``"loky"``
    otherwise. ``fn`` must be importable by name (a module-level function) for the process
    backends.
    """
    if backend is None and _SCOPES:
        scope = _SCOPES[-1]
        scope.calls += 1
        backend, address = scope.backend, address or scope.address
        n_jobs = scope.n_jobs or n_jobs
    backend = backend or ("serial" if int(n_jobs) == 1 else "loky")
    _check_backend(backend, n_jobs)
    tasks = list(tasks)
    from tqdm.auto import tqdm

    if backend == "serial" or not tasks:
        return [fn(t) for t in tqdm(tasks, desc=desc, disable=not progress, leave=False)]
    if backend == "loky":
        from joblib import Parallel, delayed

        results = Parallel(n_jobs=int(n_jobs), backend="loky", return_as="generator")(delayed(fn)(t) for t in tasks)
        return list(tqdm(results, desc=desc, total=len(tasks), disable=not progress, leave=False))
    return _run_ray(fn, tasks, int(n_jobs), address)


def _ray_init(n_jobs: int, address: str | None) -> bool:
    """Start (or connect to) Ray unless it is running; whether this call started it."""
    try:
        import ray
    except ImportError as exc:
        raise ValueError("the ray backend needs Ray: pip install 'iocgym[ray]'") from exc
    if ray.is_initialized():
        return False
    if address:
        _check_reachable(address)
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    else:
        # a local instance that names itself 127.0.0.1; Ray's GCS and raylet still listen on every
        # interface (its token authentication guards them), so on a shared network prefer loky.
        # Its session folder goes to a temporary folder that _ray_shutdown removes (Ray would
        # leave a /tmp/ray/session_* behind on every run)
        global _RAY_TEMP
        _RAY_TEMP = tempfile.mkdtemp(prefix="iocgym-ray-")
        ray.init(num_cpus=n_jobs, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False,
                 _node_ip_address="127.0.0.1", _temp_dir=_RAY_TEMP)
    return True


_RAY_TEMP: str | None = None


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """A ValueError when a ``host:port`` (or ``ray://host:port``) address does not accept a TCP
    connection: Ray itself retries for a while and prints pages of logs before its traceback."""
    import socket

    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto", "local", ...: Ray's own resolution
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ValueError(f"cannot reach the Ray cluster at {address} ({exc.strerror or exc}); start it with "
                         f"`ray start --head` or leave --address out for a local instance") from None


def _ray_shutdown() -> None:
    """Stop the Ray instance (or close the cluster connection) that :func:`_ray_init` started."""
    import ray

    global _RAY_TEMP
    ray.shutdown()
    if _RAY_TEMP is not None:
        shutil.rmtree(_RAY_TEMP, ignore_errors=True)
        _RAY_TEMP = None


def _run_ray(fn: Callable[[Any], Any], tasks: list[Any], n_jobs: int, address: str | None) -> list[Any]:
    started_here = _ray_init(n_jobs, address)  # a ValueError if Ray is not installed
    import ray

    try:
        remote = ray.remote(num_cpus=1)(fn)
        return list(ray.get([remote.remote(t) for t in tasks]))
    finally:
        if started_here:  # a local instance is stopped, a cluster connection closed
            _ray_shutdown()


def _warn_serial(module: Any, why: str, backend: str | None = None) -> None:
    import warnings

    name = getattr(module, "__name__", str(module)).rsplit(".", 1)[-1].replace("_", "-")
    warnings.warn(f"benchmark {name!r} {why}, so it ran serially; "
                  f"`iocgym sweep {name}{f' --backend {backend}' if backend else ' --jobs N'}` runs it per "
                  f"{'agent x ' if getattr(module, 'PROTOCOL', None) or getattr(module, 'DEFAULT_AGENTS', None) else ''}"
                  "seed x setting in parallel",
                  stacklevel=3)


def run_benchmark(module: Any, config: BenchmarkConfig, backend: str | None = None,
                  address: str | None = None) -> BenchmarkResult | None:
    """``module.run(config)`` with the benchmark's :func:`run_tasks` work units on ``backend``.

    This is ``iocgym bench NAME --backend B [--address A] [--jobs N]``. ``backend=None`` (or
    ``"serial"`` with one job) is the plain ``module.run(config)``. Otherwise the run happens
    inside :func:`backend_scope` with ``config.n_jobs`` workers; every unit carries its own seed,
    so the table equals the serial run's apart from timing columns. A benchmark that distributes
    nothing (it has no ``PARALLEL_UNITS``) runs serially and a warning names ``iocgym sweep``,
    which parallelizes any benchmark over agents x seeds x settings; so does one given
    ``config.n_jobs > 1`` without a backend (``iocgym bench NAME --jobs N``).
    With ``config.dry_run`` the backend's arguments are checked and ``module.run(config)`` returns
    (``None`` for a benchmark that honours it) without starting a backend.
    """
    if backend is None:
        if address:
            raise ValueError("--address needs --backend ray")
        if int(config.n_jobs) > 1 and not hasattr(module, "PARALLEL_UNITS") and not config.dry_run:
            _warn_serial(module, "uses no --jobs workers")
        return module.run(config)
    if config.dry_run:  # the backend's arguments checked as backend_scope does, no Ray started
        _check_backend(backend, config.n_jobs)
        _check_address(backend, address)
        return module.run(config)
    with backend_scope(backend, address=address, n_jobs=config.n_jobs) as scope:
        result = module.run(config)
    if scope.calls == 0 and backend != "serial" and not hasattr(module, "PARALLEL_UNITS"):
        _warn_serial(module, "distributes no work units", backend)
    result.notes.append(f"backend {backend}" + (f" at {address}" if address else "")
                        + f", {config.n_jobs} worker(s) ({scope.calls} parallel stage(s)); "
                        "the numbers equal the serial run's for the same seed apart from timings.")
    table = Path(config.out) / "table.md"
    if table.is_file():  # finish() wrote it before the note existed
        atomic_write_text(table, result.markdown())
    return result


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
    try:
        module = import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name is None or not name.startswith(exc.name):
            raise  # the module exists but one of its own imports is missing: keep the traceback
        raise ValueError(f"no benchmark {name!r}: neither a name in {sorted(BENCHMARKS)} nor an importable "
                         f"module ({exc})") from None
    if not callable(getattr(module, "run", None)):
        raise ValueError(f"module {name!r} defines no run(config): not a benchmark module")
    return module


class AgentRunsFailed(RuntimeError):
    """A sweep cell whose benchmark finished but reported failed agents (``BenchmarkResult.failed``),
    with the tracebacks the benchmark kept of them."""

    def __init__(self, message: str, tracebacks: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.tracebacks = list(tracebacks)


def _run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """One benchmark run (in a worker): returns its columns and rows, its printout swallowed.

    A cell that raises, or whose benchmark reports failed agents (``BenchmarkResult.failed``: it
    caught them and went on), returns ``{"error": "<type>: <message>"}`` instead (the traceback goes
    to ``error.txt`` in the cell's folder, and no ``cell.json`` is written, so ``resume`` runs it
    again), so that one bad cell does not discard the others.
    """
    import traceback

    from iocgym._gl import default_mujoco_gl
    default_mujoco_gl()
    import iocgym  # noqa: F401  (registers environments in a fresh worker)

    for stale in ("error.txt", CELL_RECORD):  # an earlier run's outcome of this cell
        (Path(task["out"]) / stale).unlink(missing_ok=True)
    try:
        _ensure_registered(task.get("agent_spec"))
        module = benchmark_module(task["benchmark"])
        agents = None if task["agent"] is None else [task["agent"]]
        config = BenchmarkConfig(out=Path(task["out"]), quick=task["quick"], seed=task["seed"], agents=agents,
                                 progress=False, n_jobs=1, options=dict(task["options"]))
        with contextlib.redirect_stdout(io.StringIO()):
            result = module.run(config)
        if getattr(result, "failed", None):  # the benchmark caught an agent's failure and went on
            raise AgentRunsFailed("; ".join(result.failed), list(getattr(result, "tracebacks", [])))
    except Exception as exc:  # noqa: BLE001  (reported per cell; KeyboardInterrupt still stops the sweep)
        folder = Path(task["out"])
        folder.mkdir(parents=True, exist_ok=True)
        caught = exc.tracebacks if isinstance(exc, AgentRunsFailed) else []  # the agents' own, else this one
        atomic_write_text(folder / "error.txt", "".join(caught or [traceback.format_exc()]))
        first = (str(exc).strip().splitlines() or [""])[0]
        return {"error": f"{type(exc).__name__}: {first}"[:300]}
    outcome = {"columns": list(result.columns), "rows": [dict(r) for r in result.rows]}
    _write_cell_record(task, outcome)
    return outcome


CELL_RECORD = "cell.json"  # a finished cell's configuration and rows: present only once the cell completed


def _cell_key(task: dict[str, Any]) -> str | None:
    """What makes two cells the same run, as canonical JSON text (so ``1``, ``1.0`` and ``true`` differ):
    benchmark, agent and its registration, seed, size, options, iocgym version; ``None`` for options
    JSON cannot hold (such a cell is not recorded, and always runs)."""
    import iocgym

    key = {"benchmark": task["benchmark"], "agent": task["agent"], "agent_spec": _spec_fingerprint(task.get("agent_spec")),
           "seed": task["seed"], "quick": task["quick"], "options": task["options"], "iocgym": iocgym.__version__}
    try:
        return json.dumps(key, sort_keys=True, default=json_default, allow_nan=True)
    except (TypeError, ValueError):
        return None


def _spec_fingerprint(spec: Any) -> dict[str, Any] | None:
    """An agent's registration as plain data: a re-registered agent with new defaults is another cell."""
    if spec is None:
        return None
    factory = spec.factory if isinstance(spec.factory, str) else (
        f"{getattr(spec.factory, '__module__', '?')}:{getattr(spec.factory, '__qualname__', repr(spec.factory))}")
    return {"factory": factory, "protocols": list(spec.protocols),
            "defaults": json.dumps(spec.defaults, sort_keys=True, default=repr),
            "quick_defaults": json.dumps(spec.quick_defaults, sort_keys=True, default=repr)}


def _json_exact(value: Any) -> bool:
    """Whether ``json`` gives ``value`` back as the table would show it: None, bool, int, float64 and str,
    in lists and str-keyed dicts (numpy float64 / integer / bool scalars count as their Python kind;
    float32, tuples, arrays and other keys do not)."""
    if value is None or isinstance(value, (bool, np.bool_, str, int, np.integer)):
        return True
    if isinstance(value, (float, np.floating)):
        return isinstance(value, float)  # Python float and np.float64 (a float subclass); not float32/16
    if isinstance(value, list):
        return all(_json_exact(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _json_exact(v) for k, v in value.items())
    return False


def _write_cell_record(task: dict[str, Any], outcome: dict[str, Any]) -> None:
    """Record a finished cell for ``run_sweep(resume=True)``. A cell whose options or rows JSON cannot
    give back exactly (:func:`_json_exact`) is not recorded: on resume it runs again."""
    key = _cell_key(task)
    if key is None or not _json_exact(outcome):
        return
    folder = Path(task["out"])
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / CELL_RECORD, json.dumps({"key": key, **outcome}, default=json_default, indent=1))


def _recorded_outcome(task: dict[str, Any]) -> dict[str, Any] | None:
    """The rows of this cell from an earlier sweep into the same folder, if it finished with the same key."""
    path = Path(task["out"]) / CELL_RECORD
    key = _cell_key(task)
    try:
        record = json.loads(path.read_text()) if key is not None else None
    except (OSError, ValueError):
        return None  # never finished, interrupted, or unreadable: run it
    if not isinstance(record, dict) or record.get("key") != key:
        return None
    if not isinstance(record.get("columns"), list) or not isinstance(record.get("rows"), list):
        return None
    return {"columns": record["columns"], "rows": record["rows"]}


def _agent_specs(names: Sequence[str | None]) -> dict[str, Any]:
    """The registry entries of ``names`` (a benchmark may also take names it knows itself)."""
    from iocgym.agents import get_spec

    specs = {}
    for name in names:
        if name is None:
            continue
        try:
            specs[name] = get_spec(name)
        except ValueError:
            pass  # not a registered agent: the benchmark's own name for a variant, or its error
    return specs


def _ensure_registered(spec: Any) -> None:
    """Register ``spec`` in this process unless the same entry is here: an agent registered (or
    overwritten) by the caller's script, not by a plug-in entry point, exists only in the parent."""
    if spec is None:
        return
    from iocgym.agents import get_spec, register

    try:
        here = get_spec(spec.name)
    except ValueError:
        here = None
    try:
        same = here == spec
    except ValueError:  # defaults holding arrays have no single truth value: register again
        same = False
    if not same:  # unknown here, or the caller overwrote it (register(..., overwrite=True))
        register(spec.name, spec.factory, tuple(spec.protocols), spec.description, dict(spec.defaults),
                 source=spec.source, quick_defaults=dict(spec.quick_defaults), overwrite=True)


class SweepCellsFailed(RuntimeError):
    """Some cells of :func:`run_sweep` raised; the table of the others was written (``result``)."""

    def __init__(self, message: str, result: BenchmarkResult, failed: list[str]) -> None:
        super().__init__(message)
        self.result, self.failed = result, failed


def precheck(module: Any, tasks: Sequence[dict[str, Any]]) -> int:
    """Dry-run each distinct (agent, setting) cell of ``tasks`` (:func:`run_sweep`'s) in this process.

    For a module with ``SUPPORTS_DRY_RUN`` (every built-in benchmark), ``module.run`` gets the
    configuration the cell would (quick, options with the setting, agents) with ``dry_run=True``:
    it checks it and returns before any work, so a bad value anywhere in the grid raises its
    ``ValueError`` before any cell has run. Seeds are checked by the sweep itself, so each
    (agent, setting) is dry-run once, with its first seed. A module without ``SUPPORTS_DRY_RUN``
    (a third-party benchmark) is not pre-checked. Returns the number of dry runs.
    """
    if not getattr(module, "SUPPORTS_DRY_RUN", False):
        return 0
    seen: list[tuple[Any, Any]] = []  # settings may hold unhashable values (JSON lists)
    for task in tasks:
        key = (task["agent"], task["options"])
        if key in seen:
            continue
        seen.append(key)
        agents = None if task["agent"] is None else [task["agent"]]
        module.run(BenchmarkConfig(out=Path(task["out"]), quick=task["quick"], seed=task["seed"], agents=agents,
                                   progress=False, n_jobs=1, options=dict(task["options"]), dry_run=True))
    return len(seen)


def sweep_agents(module: Any) -> list[str | None]:
    """The cells of a sweep without ``agents``: one per default agent, else one default run.

    A benchmark's ``DEFAULT_AGENTS`` that are all registered agents give one cell each; ``None``
    (as in ``pendulum``) means every registered agent implementing its ``PROTOCOL``, as ``iocgym
    bench`` does. A benchmark without agents (``[]``) or whose defaults are its own variants rather
    than registered agents (``handwriting-adaptation``) gives one cell, ``[None]``: the benchmark
    run with ``config.agents = None``.
    """
    from iocgym.agents import agent_specs

    specs = agent_specs()
    default = getattr(module, "DEFAULT_AGENTS", None)
    if default is None:
        protocol = getattr(module, "PROTOCOL", None)
        protocols = {protocol} if isinstance(protocol, str) else set(protocol or ())
        default = [s.name for s in specs if protocols & set(s.protocols)]
    default = list(default)
    registered = {s.name for s in specs}
    return default if default and set(default) <= registered else [None]


def run_sweep(
    benchmark: str,
    agents: Sequence[str] | None,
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
    resume: bool = False,
) -> BenchmarkResult:
    """Run ``benchmark`` once per (agent, seed, setting) and stack the tables.

    Args:
        benchmark: a name in :data:`iocgym.benchmarks.BENCHMARKS`, or the dotted path of a module
            that follows the benchmark-module convention (a third-party benchmark).
        agents: agent names (each cell runs one), or ``None`` for :func:`sweep_agents`.
        seeds: master seeds (each cell's ``config.seed``), non-negative integers.
        settings: ``{option: [values]}``; their product is swept, each passed as ``--set``.
        out: folder of the stacked table; each cell writes under ``out/cells/``.
        options: ``--set`` options common to every cell.
        n_jobs / backend / address: see :func:`run_tasks`.
        resume: reuse the cells an earlier sweep into the same ``out`` finished. A cell that
            completes writes ``cell.json`` in its folder (its benchmark, agent, seed, size, options,
            the iocgym version and its rows); with ``resume`` a cell whose record matches is not
            run again, and every other cell (interrupted, failed, changed, or never run) is. The
            record does not know about edits to the code between the runs: delete a cell's folder
            to run it again. The records are written and read where ``out`` is: with Ray on a
            cluster without a shared filesystem the workers write them on their own machines and
            a resumed sweep runs every cell again. Rows JSON cannot give back exactly (float32,
            tuples, arrays) are not recorded; such a cell always runs.

    Returns:
        The stacked :class:`BenchmarkResult` (columns ``agent``, ``seed``, the setting keys, then
        the benchmark's); it is also written to ``out`` by :func:`finish`. With two or more seeds
        ``out/summary.md`` and ``out/summary.csv`` hold :func:`summarize_seeds` of it.

    Raises:
        ValueError: unknown benchmark, bad or repeated seeds, agents or setting values, an
            ``address`` without the ray backend, or (before any cell runs, see :func:`precheck`)
            a cell's configuration that its benchmark refuses.
        SweepCellsFailed: cells that raised while running; the others' table was written first
            (the exception's ``result``), each failure is a note and its traceback the cell's
            ``error.txt``.
    """
    module = benchmark_module(benchmark)  # a ValueError lists the known names
    cells: list[str | None] = sweep_agents(module) if agents is None else list(agents)
    bad_seeds = [s for s in seeds if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0]
    if bad_seeds:
        raise ValueError(f"seeds must be non-negative integers, got {bad_seeds}")
    seeds = [int(s) for s in seeds]
    if not cells or not seeds:
        raise ValueError("a sweep needs at least one agent and one seed")
    _check_address(backend, address)
    # a repeated seed, agent or value would run the same cell twice into one folder
    for what, values in (("seeds", seeds), ("agents", cells), *((f"{k} values", v) for k, v in (settings or {}).items())):
        repeated = sorted({repr(v) for v in values if list(values).count(v) > 1})
        if repeated:
            raise ValueError(f"sweep {what} repeat {', '.join(repeated)}: give each once")
    out = Path(out)
    combos = grid(settings)
    specs = _agent_specs(cells)  # shipped to the workers: an agent registered by the caller's script
    tasks = []
    for setting in combos:
        for agent in cells:
            for seed in seeds:
                tag = f"{agent or 'default'}_seed{seed}_{_setting_tag(setting)}"
                tasks.append({"benchmark": benchmark, "agent": agent, "agent_spec": specs.get(agent), "seed": seed,
                              "quick": quick,
                              "options": {**(options or {}), **setting}, "setting": setting,
                              "out": str(out / "cells" / tag)})
    precheck(module, tasks)  # a user mistake in any cell fails before the first cell runs
    results: list[dict[str, Any] | None] = [_recorded_outcome(task) if resume else None for task in tasks]
    to_run = [i for i, res in enumerate(results) if res is None]
    with Timer() as t:
        fresh = run_tasks(_run_cell, [tasks[i] for i in to_run], n_jobs=n_jobs, backend=backend, address=address,
                          progress=progress_bar, desc=f"sweep {benchmark}") if to_run else []
    for i, res in zip(to_run, fresh):
        results[i] = res
    setting_keys = list((settings or {}).keys())
    per_agent = cells != [None]
    columns = [*(["agent"] if per_agent else []), "seed", *setting_keys]
    rows = []
    failed: list[str] = []
    shared: set[tuple[int, str, str]] = set()  # reference rows every cell repeats (pendulum's "demonstrations"): kept once
    for task, res in zip(tasks, results):
        if "error" in res:
            failed.append(f"{task['agent'] or 'default'} seed {task['seed']}"
                          f"{' ' + _setting_tag(task['setting']) if task['setting'] else ''}: {res['error']}")
            continue
        for c in res["columns"]:
            if c not in columns:
                columns.append(c)
        for row in res["rows"]:
            if per_agent and row.get("agent", task["agent"]) != task["agent"]:
                key = (task["seed"], repr(task["setting"]),
                       repr(sorted((k, v) for k, v in row.items() if not is_timing_cell(row, k))))
                if key in shared:
                    continue
                shared.add(key)
            rows.append({**({"agent": task["agent"]} if per_agent else {}), "seed": task["seed"], **task["setting"],
                         **row})
    agents_text = _count(len(cells), "agent") if per_agent else "the benchmark's default agents"
    notes = [f"{len(tasks)} runs of `iocgym bench {benchmark}{' --quick' if quick else ''}` "
             f"({agents_text} x {_count(len(seeds), 'seed')} x {_count(len(combos), 'setting')}), backend "
             f"{backend or ('serial' if n_jobs == 1 else 'loky')}, {n_jobs} worker(s), wall time {t.seconds:.1f} s; "
             f"{machine_note()}."]
    if len(to_run) < len(tasks):
        notes.append(f"resumed: {_count(len(tasks) - len(to_run), 'cell')} of {len(tasks)} reused from the earlier "
                     f"run's {CELL_RECORD} records (their timings are that run's), {len(to_run)} run now.")
    notes += [f"FAILED {f} (traceback in the cell's error.txt)" for f in failed]
    result = BenchmarkResult(f"sweep-{benchmark}", rows, columns, notes)
    result.wall_seconds = t.seconds  # type: ignore[attr-defined]
    finish(result, out, echo=echo)
    if len(seeds) > 1:
        summary = summarize_seeds(rows, columns, setting_keys, per_agent)
        result.files += write_summary(summary, out)
        if echo:
            print(f"wrote {out / 'summary.md'} (mean over seeds with 95% intervals) and {out / 'summary.csv'}")
    if failed:
        raise SweepCellsFailed(f"{len(failed)} of {len(tasks)} sweep cells failed, the table of the others is in "
                               f"{out}: {failed[0]}" + (f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""),
                               result, failed)
    return result


_SUMMARY_NOTE = ("{n_seeds} seeds; the k-th row of one agent and setting in each seed's run is one benchmark row; each "
                 "number is the mean over the seeds with its two-sided 95% Student-t interval [low, high] (n - 1 degrees "
                 "of freedom; n/a, NaN and blank cells left out, so a column can have fewer values than `seeds`; not "
                 "clipped to a rate's [0, 1]: with few seeds the interval of a rate can reach past it), a timing column "
                 "the median; a value equal in every seed is shown as it is, text that differs as its "
                 "distinct values joined by ' / '.")
_MISSING = {"", "n/a", "nan", "none"}


def _numeric(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _is_missing(value: Any) -> bool:
    return value is None or (isinstance(value, str) and value.strip().lower() in _MISSING)


def summarize_seeds(rows: Sequence[dict[str, Any]], columns: Sequence[str], setting_keys: Sequence[str],
                    per_agent: bool) -> BenchmarkResult:
    """The sweep's table over seeds: one row per (agent, setting, benchmark row), means and intervals.

    A benchmark emits its rows in a fixed order, so the k-th row that one agent and setting give
    in each seed's run is the same benchmark row (pendulum's two ``ensemble-ioc`` rows, M = 5 and
    M = 50, are its first and second). Where the seeds give an agent and setting different
    numbers of rows, they are not matched (a note says so). A numeric column becomes its mean
    over the seeds (``col``), sample standard deviation (``col sd``) and the two-sided 95%
    Student-t interval of the mean (``col ci95 low`` / ``high``); a timing column or cell
    (:func:`is_timing_cell`) its median, and a column with a single value that value; NaN,
    blank and ``n/a`` cells are left out. A value equal in every seed is kept as it is, so
    identifiers such as ``M`` stay whole; text that differs between seeds (a selected ``K=...``,
    an interval written into a ``case``) is shown as its distinct values joined by `` / ``. The
    interval is over seeds (each seed's value one draw), not within a run.
    """
    from scipy.stats import t as student_t

    id_columns = [*(["agent"] if per_agent else []), *setting_keys]
    data_columns = [c for c in columns if c not in ("seed", *id_columns)]
    cells: dict[tuple, dict[Any, list[dict[str, Any]]]] = {}
    for row in rows:
        key = tuple(repr(row.get(c)) for c in id_columns)
        cells.setdefault(key, {}).setdefault(row["seed"], []).append(row)
    out_rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for by_seed in cells.values():
        counts = sorted({len(v) for v in by_seed.values()})
        if len(counts) > 1:
            first = next(iter(by_seed.values()))[0]
            what = ", ".join(f"{c} {first.get(c)}" for c in id_columns) or "the benchmark"
            notes.append(f"not summarized: {what} gives {' or '.join(map(str, counts))} rows depending on the seed")
            continue
        for place in range(counts[0]):
            group = [seed_rows[place] for seed_rows in by_seed.values()]
            out_rows.append(_summary_row(group, id_columns, data_columns, student_t))
    csv_columns = [*id_columns, "seeds"]
    for c in data_columns:
        csv_columns += [c] + [f"{c} {k}" for k in ("sd", "ci95 low", "ci95 high")
                              if any(f"{c} {k}" in r for r in out_rows)]
    n_seeds = len({r["seed"] for r in rows})
    return BenchmarkResult("sweep-summary", out_rows, csv_columns, [_SUMMARY_NOTE.format(n_seeds=n_seeds), *notes])


def _summary_row(group: list[dict[str, Any]], id_columns: list[str], data_columns: list[str],
                 student_t: Any) -> dict[str, Any]:
    summary: dict[str, Any] = {c: group[0].get(c) for c in id_columns}
    summary["seeds"] = len(group)
    for c in data_columns:
        values = [r.get(c, "") for r in group]
        if all(v == values[0] for v in values):
            summary[c] = values[0]
            continue
        if not all(_numeric(v) or _is_missing(v) for v in values):
            summary[c] = " / ".join(dict.fromkeys(str(v) for v in values))
            continue
        x = np.array([float(v) for v in values if _numeric(v)], dtype=float)
        x = x[np.isfinite(x)]
        if x.size < 2 or is_timing_cell(group[0], c):  # one value has no interval
            summary[c] = float(np.median(x)) if x.size else float("nan")
            continue
        mean, sd = float(x.mean()), float(x.std(ddof=1))
        half = float(student_t.ppf(0.975, x.size - 1) * sd / np.sqrt(x.size))
        summary.update({c: mean, f"{c} sd": sd, f"{c} ci95 low": mean - half, f"{c} ci95 high": mean + half})
    return summary


def _summary_cell(row: dict[str, Any], column: str) -> Any:
    low, high = row.get(f"{column} ci95 low"), row.get(f"{column} ci95 high")
    if low is None:
        return row.get(column, "")
    return f"{_fmt(row[column])} [{_fmt(low)}, {_fmt(high)}]"


def write_summary(summary: BenchmarkResult, out: Path) -> list[Path]:
    """Write ``summary.csv`` (every column) and ``summary.md`` (``mean [low, high]`` cells), atomically."""
    shown = [c for c in summary.columns if not c.endswith((" sd", " ci95 low", " ci95 high"))]
    md_rows = [{c: _summary_cell(r, c) for c in shown} for r in summary.rows]
    atomic_write_text(out / "summary.md", markdown_table(md_rows, shown, summary.notes))
    atomic_write_csv(out / "summary.csv", summary.rows, summary.columns)
    return [out / "summary.md", out / "summary.csv"]


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def same_numbers(a: BenchmarkResult, b: BenchmarkResult) -> bool:
    """Whether two sweep results agree on every non-timing cell (floats compared exactly, NaN == NaN)."""
    if a.columns != b.columns or len(a.rows) != len(b.rows):
        return False
    for ra, rb in zip(a.rows, b.rows):
        for c in a.columns:
            if is_timing_cell(ra, c):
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
