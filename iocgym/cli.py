"""The ``iocgym`` command: environments, agents, datasets and benchmarks.

User mistakes (unknown names, bad options, corrupt files) print one line ``iocgym: error: ...``
on stderr and exit with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence


class CLIError(Exception):
    """A user mistake reported as one line with exit code 2."""


def _out_folder(text: str | None, default: Path) -> Path:
    """The ``--out`` folder: ``default`` when not given. An existing file, or a place where no
    folder can be made, is a CLIError before any work (probed with a temporary folder in the
    nearest existing parent, removed at once: nothing is created yet)."""
    import tempfile

    out = Path(text) if text else default
    if out.is_symlink() and not out.exists():
        raise CLIError(f"--out {out} is a broken symbolic link; give a folder (it is created if missing)")
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out} is an existing file; give a folder (it is created if missing)")
    parent = out if out.exists() else next((q for q in out.absolute().parents if q.exists()), Path("/"))
    if not parent.is_dir():
        raise CLIError(f"--out {out}: {parent} is a file, not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".iocgym-probe-", dir=parent)).rmdir()
    except OSError as exc:
        raise CLIError(f"--out {out}: cannot create a folder in {parent} ({exc.strerror or exc})") from None
    return out


def _out_file(text: str) -> Path:
    """An ``--out`` file: not an existing folder, and its folder can be made (checked, as for
    :func:`_out_folder`, before any work; nothing is created yet)."""
    out = Path(text)
    if out.is_dir():
        raise CLIError(f"--out {out} is a folder; give a file name")
    if out.parent.exists() and not out.parent.is_dir():
        raise CLIError(f"--out {out}: {out.parent} is a file, not a folder")
    _out_folder(str(out.parent), Path("."))
    return out


def _positive(text: str) -> int:
    """argparse type of a count: a positive integer."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _seed(text: str) -> int:
    """argparse type of ``--seed``: numpy seeds are non-negative integers."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    import json

    options: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise CLIError(f"--set expects key=value, got {item!r}")
        try:
            options[key] = json.loads(raw)
        except json.JSONDecodeError:
            options[key] = raw
    return options


def cmd_envs(args: argparse.Namespace) -> int:
    from iocgym.envs import ENV_SPECS

    if not ENV_SPECS:
        print("no environments registered")
    width = max((len(s.id) for s in ENV_SPECS), default=0)
    for spec in ENV_SPECS:
        print(f"{spec.id:<{width}}  [{spec.thesis_section}] {spec.description}")
    return 0


def cmd_agents(args: argparse.Namespace) -> int:
    from iocgym.agents import agent_specs

    specs = agent_specs(args.protocol)
    if not specs:
        print("no agents registered" + (f" for protocol {args.protocol}" if args.protocol else ""))
    _print_agents(specs)
    return 0


def _print_agents(specs: Sequence[Any]) -> None:
    """One aligned line per agent: name, protocols, description and, for a plug-in's, its source."""
    width = max((len(s.name) for s in specs), default=0)
    protocols = {s.name: ", ".join(s.protocols) or "—" for s in specs}
    pwidth = max((len(p) for p in protocols.values()), default=0)
    for s in specs:
        origin = "" if s.source == "iocgym" else f" (from {s.source})"
        print(f"{s.name:<{width}}  {protocols[s.name]:<{pwidth}}  {s.description}{origin}")


def cmd_data_info(args: argparse.Namespace) -> int:
    from iocgym.datasets import dataset_info

    for line in dataset_info():
        print(line)
    return 0


def cmd_data_download(args: argparse.Namespace) -> int:
    from iocgym.datasets.download import download_uji

    path = download_uji(version=args.version, url=args.url, force=args.force, progress=not args.quiet)
    print(f"UJI Pen Characters v{args.version} is at {path}")
    return 0


def cmd_data_generate(args: argparse.Namespace) -> int:
    """Generate (or reuse) a cached generated dataset and print its size and the throughput."""
    import time

    from iocgym.datasets import image_motion as im

    if args.n_per_char < 1:
        raise CLIError(f"--n-per-char must be >= 1, got {args.n_per_char}")
    if args.jobs == 0 or args.jobs < -1:
        raise CLIError(f"--jobs must be >= 1 or -1, got {args.jobs}")
    if args.out:
        _out_file(args.out)  # before the generation, which can take a while
    augmenter = None
    if args.augmenter == "ensemble":
        from iocgym.agents.lognormal_handwriting import LognormalHandwritingModel

        augmenter = LognormalHandwritingModel(random_state=args.seed)
    t0 = time.perf_counter()
    pairs = im.load_image_motion(n_per_char=args.n_per_char, chars=args.chars, seed=args.seed, n_jobs=args.jobs,
                                 progress=not args.quiet, refresh=args.refresh, augmenter=augmenter)
    elapsed = time.perf_counter() - t0
    manifest = pairs.meta
    print(f"{len(pairs)} image-motion pairs ({len(set(pairs.labels.tolist()))} characters, "
          f"{int((~pairs.augmented).sum())} UJI originals) at {manifest['path']}")
    if manifest.get("from_cache"):
        print(f"reused the cache (generator version {manifest['generator_version']}); generating took "
              f"{manifest['seconds']:.1f} s = {manifest['pairs_per_second']:.2f} pairs/s with {manifest['n_jobs']} job(s)")
    else:
        print(f"generated in {elapsed:.1f} s: {len(pairs) / elapsed:.2f} pairs/s with {args.jobs} job(s) "
              f"on {os.cpu_count()} cores")
    if args.out:
        print(f"saved a copy to {pairs.save(args.out)}")
    return 0


def _option_summary(module: Any) -> str:
    """The ``--set`` options a benchmark module declares: a table of their full and ``--quick``
    defaults where it keeps them (``FULL`` / ``QUICK``), else their names."""
    full = getattr(module, "FULL", None) or getattr(module, "_FULL", None)
    quick = getattr(module, "QUICK", None) or getattr(module, "_QUICK", None) or {}
    if isinstance(full, dict) and full:
        width = max(len(k) for k in full)
        lines = ["\n--set options (default / with --quick; the text above says what each does):"]
        for key, value in full.items():
            q = quick.get(key, value)
            lines.append(f"  {key:<{width}}  {value!r}" + (f" / {q!r}" if q != value else ""))
        return "\n".join(lines)
    names = (getattr(module, "OPTIONS", None) or getattr(module, "_OPTIONS", None)
             or getattr(module, "_OPTION_TYPES", None) or getattr(module, "OPTION_NAMES", None) or ())
    return f"\n--set options: {', '.join(sorted(names))}" if names else ""


def cmd_bench(args: argparse.Namespace) -> int:
    from iocgym.benchmarks import BENCHMARKS, get_benchmark
    from iocgym.benchmarks.common import BenchmarkConfig

    if args.name is None:
        if args.list_agents:
            raise CLIError("--list-agents needs a benchmark NAME: iocgym bench NAME --list-agents")
        from importlib import import_module

        for name, module in sorted(BENCHMARKS.items()):
            print(f"{name:<24} {getattr(import_module(module), 'DESCRIPTION', '')}")
        return 0
    from iocgym.benchmarks import agent_problem

    module = get_benchmark(args.name)
    if args.describe:
        import inspect

        print(inspect.cleandoc(module.__doc__ or f"{args.name}: no description"))
        print(_option_summary(module))
        return 0
    if args.list_agents:
        from iocgym.agents import agent_specs

        reason = getattr(module, "NO_AGENTS_REASON", None)
        if reason:
            print(f"{args.name} takes no agents ({reason})")
            return 0
        _print_agents([s for s in agent_specs() if agent_problem(module, s.name) is None])
        return 0
    agents = None
    if args.agents is not None:
        agents = [a.strip() for a in args.agents.split(",") if a.strip()]
        if not agents:
            raise CLIError("--agents needs at least one agent name (leave it out for the benchmark's defaults)")
        repeated = sorted({a for a in agents if agents.count(a) > 1})
        if repeated:
            raise CLIError(f"--agents repeats {', '.join(repeated)}: give each once")
        for a in agents:
            problem = agent_problem(module, a)  # an unknown name is a ValueError: one line, exit 2
            if problem:
                raise CLIError(problem)
    if args.jobs == 0 or args.jobs < -1:
        raise CLIError(f"--jobs must be >= 1 or -1 (every core), got {args.jobs}")
    if args.dry_run and not getattr(module, "SUPPORTS_DRY_RUN", False):
        raise CLIError(f"benchmark {args.name!r} has no dry run (its module does not set SUPPORTS_DRY_RUN)")
    out = _out_folder(args.out, Path("results") / args.name)
    options = _parse_set(args.set or [])
    if args.part is not None:
        if not hasattr(module, "PARTS"):
            raise CLIError(f"benchmark {args.name!r} has no parts; --part is for those with PARTS (mail-delivery)")
        options["part"] = args.part
    config = BenchmarkConfig(
        out=out, quick=args.quick, seed=args.seed, agents=agents, progress=not args.quiet,
        n_jobs=args.jobs, options=options, dry_run=args.dry_run,
    )
    from iocgym.benchmarks.parallel import run_benchmark

    result = run_benchmark(module, config, backend=args.backend, address=args.address)
    if args.dry_run:  # a mistake was a ValueError above: one line, exit 2
        print(f"{args.name}{' --quick' if args.quick else ''}: options {options or '{}'} and agents "
              f"{agents or 'default'} are valid (dry run: nothing was run or written)")
        return 0
    failed = list(getattr(result, "failed", None) or [])
    if failed:  # the table of the others was written; work was done, so not a usage error (2)
        print(f"iocgym: error: {len(failed)} agent run(s) of {args.name} failed, the table of the others is in "
              f"{out}: {failed[0]}" + (f" (and {len(failed) - 1} more, under the table)" if len(failed) > 1 else ""),
              file=sys.stderr)
        return 1
    return 0


def _demo_policy(args: argparse.Namespace, env_id: str):
    """The ``act(obs)`` a demo runs: a loaded SB3 agent, a registered agent, or random actions."""
    if args.load:
        from iocgym.agents.baselines.sb3 import SB3Agent

        return SB3Agent.load(args.load).act, f"SB3 agent from {args.load}"
    if not args.agent:
        return None, "random actions"
    from iocgym.agents import agent_specs, get_spec, make
    from iocgym.benchmarks.sb3 import is_sb3_agent

    spec = get_spec(args.agent)
    if not is_sb3_agent(spec.name):
        usable = ", ".join(s.name for s in agent_specs() if is_sb3_agent(s.name))
        why = ("is no Policy" if "Policy" not in spec.protocols else
               "needs demonstrations or a reference from its benchmark, which a demo cannot give it")
        raise CLIError(f"agent {args.agent!r} {why}; --agent trains a reinforcement-learning agent on the env "
                       f"({usable}), or --load a saved one")
    agent = make(args.agent, quick=True)
    print(f"training {args.agent} on {env_id} for {args.timesteps or 'its quick budget of'} steps ...", file=sys.stderr)
    agent.fit(env_id, total_timesteps=args.timesteps)
    return agent.act, f"agent {args.agent}"


def cmd_demo(args: argparse.Namespace) -> int:
    """Render one rollout of ``ENV_ID`` to a GIF or MP4 with imageio."""
    from iocgym._gl import default_mujoco_gl
    default_mujoco_gl()
    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise CLIError(f"--out must end in .gif or .mp4, got {out.name!r}")
    _out_file(args.out)  # before the rollout (and any training)
    if args.steps < 1 or args.fps < 1:
        raise CLIError("--steps and --fps must be positive")
    import gymnasium

    import iocgym  # noqa: F401  (registers the environments)

    if args.env_id not in gymnasium.registry:
        from iocgym.envs import env_ids

        raise CLIError(f"unknown environment {args.env_id!r}; registered: {', '.join(env_ids()) or '(none)'}")
    act, what = _demo_policy(args, args.env_id)
    try:
        env = gymnasium.make(args.env_id, render_mode="rgb_array")
    except gymnasium.error.Error as exc:
        raise CLIError(f"cannot render {args.env_id}: {exc}") from exc
    try:
        obs, _ = env.reset(seed=args.seed)
        env.action_space.seed(args.seed)
        frames, total = [env.render()], 0.0
        for _ in range(args.steps):
            action = env.action_space.sample() if act is None else act(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            frames.append(env.render())
            if terminated or truncated:
                break
    except gymnasium.error.Error as exc:
        raise CLIError(f"cannot render {args.env_id}: {exc}") from exc
    finally:
        env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".gif":
        import imageio.v3 as iio

        iio.imwrite(out, frames, duration=1000.0 / args.fps, loop=0)
    else:
        import imageio.v2 as iio2

        import numpy as np

        # H.264 needs even frame sizes: pad the bottom/right edge by one pixel where odd
        h, w = frames[0].shape[:2]
        frames = [np.pad(f, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge") for f in frames]
        iio2.mimwrite(out, frames, fps=args.fps, macro_block_size=2)
    print(f"wrote {out}: {len(frames)} frames of {args.env_id} ({what}), return {total:.4g}")
    return 0


def _csv_list(text: str | None, kind: type = str, flag: str = "") -> list:
    items = [t.strip() for t in (text or "").split(",") if t.strip()]
    try:
        return [kind(t) for t in items]
    except ValueError as exc:
        bad = [t for t in items if not t.lstrip("-").isdigit()] if kind is int else []
        raise CLIError(f"{flag or 'the list'} must be comma-separated integers, got {', '.join(map(repr, bad))} "
                       f"in {text!r}" if bad else f"bad list {text!r}: {exc}") from exc


def _grid_values(key: str, raw: str) -> list:
    """The values of ``--grid KEY=RAW``: ``v1,v2,...`` (each read as ``--set`` reads a value), or a
    JSON list ``[v1, v2, ...]`` whose items may themselves be lists (``ensemble_sizes=[[5,50],[5]]``)."""
    import json

    if raw.lstrip().startswith("["):
        try:
            values = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise CLIError(f"--grid {key}={raw}: not a JSON list ({exc.msg}); give v1,v2,... or [v1, v2, ...]") from None
        if not values:
            raise CLIError(f"--grid {key} needs at least one value")
        return values
    return [_parse_set([f"{key}={v}"])[key] for v in raw.split(",")]


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run a benchmark over agents x seeds x settings, serially, on processes or on Ray."""
    from iocgym.benchmarks import parallel

    parallel.benchmark_module(args.name)  # an unknown name fails before any work
    if args.jobs == 0 or args.jobs < -1:
        raise CLIError(f"--jobs must be >= 1 or -1 (every core), got {args.jobs}")
    if args.jobs == -1:
        args.jobs = os.cpu_count() or 1
    agents = _csv_list(args.agents) or None  # None: parallel.sweep_agents, the benchmark's defaults
    if args.agents is not None and agents is None:
        raise CLIError("--agents needs at least one agent name (leave it out for the benchmark's defaults)")
    seeds = _csv_list(args.seeds, int, "--seeds") or [0]
    settings = {}
    for item in args.grid or []:
        key, sep, raw = item.partition("=")
        if not sep or not key or not raw:
            raise CLIError(f"--grid expects key=v1,v2,..., got {item!r}")
        settings[key] = _grid_values(key, raw)
    out = _out_folder(args.out, Path("results") / f"sweep-{args.name}")
    common = dict(agents=agents, seeds=seeds, settings=settings, quick=args.quick,
                  options=_parse_set(args.set or []), address=args.address)
    if args.compare_serial and args.resume:
        raise CLIError("--resume reuses finished cells, --compare-serial times every cell: give one of them")
    if args.compare_serial:
        try:
            report = parallel.compare_serial_parallel(args.name, n_jobs=args.jobs, backend=args.backend or "loky",
                                                      out=out, progress_bar=not args.quiet, echo=False, **common)
        except parallel.SweepCellsFailed as exc:  # as below: work was done, exit 1
            print(f"iocgym: error: {exc}", file=sys.stderr)
            return 1
        print(report["parallel"].markdown())
        print(f"serial {report['serial_s']:.1f} s, {report['backend']} with {report['n_jobs']} workers "
              f"{report['parallel_s']:.1f} s: speed-up {report['speedup']:.2f}x; "
              f"numbers identical to the serial run: {report['identical']}")
        return 0
    try:
        parallel.run_sweep(args.name, out=out, n_jobs=args.jobs, backend=args.backend,
                           progress_bar=not args.quiet, resume=args.resume, **common)
    except parallel.SweepCellsFailed as exc:  # work was done: not a usage error (2)
        print(f"iocgym: error: {exc}", file=sys.stderr)
        return 1
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """The studio web app: Draw (thesis 5.6.4) and the 4.7.2.2 study (iocgym.studio)."""
    from iocgym.studio.app import serve

    if not 0 <= args.port <= 65535:
        raise CLIError(f"--port must be in 0..65535, got {args.port}")
    if args.threads < 1:
        raise CLIError(f"--threads must be >= 1, got {args.threads}")
    if args.db and Path(args.db).is_dir():
        raise CLIError(f"--db {args.db} is a folder; give the SQLite file to use (created if missing)")
    config = None
    if args.study_config:
        import json as _json

        try:
            config = _json.loads(Path(args.study_config).read_text())
        except _json.JSONDecodeError as exc:
            raise CLIError(f"--study-config {args.study_config}: not JSON ({exc})") from exc
        except OSError as exc:
            raise CLIError(f"--study-config {args.study_config}: cannot read it ({exc.strerror or exc})") from exc
    if args.assoc_vae and not Path(args.assoc_vae).expanduser().is_file():
        raise CLIError(f"--assoc-vae {args.assoc_vae}: no such file (an AssocVAE checkpoint, e.g. "
                       "results/image-to-motion/assoc_vae.pt from `iocgym bench image-to-motion`)")
    serve(host=args.host, port=args.port, db_path=args.db, admin_token=args.admin_token, threads=args.threads,
          study_config=config, assoc_vae=args.assoc_vae)
    return 0


def cmd_study_analyze(args: argparse.Namespace) -> int:
    """The 4.7.2.2 statistics of a studio database, a Markdown table and a Fig. 4.17-style plot."""
    from iocgym.studio.analysis import analyze_db, figure_png

    if not Path(args.db).is_file():
        raise CLIError(f"no studio database at {args.db}")
    out = _out_folder(args.out, Path()) if args.out else None
    report = analyze_db(args.db, study_id=args.study, alpha=args.alpha, delta=args.delta, machine=not args.no_machine)
    text = report.markdown()
    print(text, end="")
    if out is not None:
        import json as _json

        from iocgym.datasets._home import write_bytes_atomic

        out.mkdir(parents=True, exist_ok=True)
        png = figure_png(report)  # drawn before anything is written; each file is replaced atomically
        write_bytes_atomic(out / "study.md", text.encode("utf-8"))
        write_bytes_atomic(out / "study.json", _json.dumps(report.to_dict(), indent=1).encode("utf-8"))
        write_bytes_atomic(out / "fig4_17.png", png)
        print(f"wrote {out / 'study.md'}, {out / 'study.json'}, {out / 'fig4_17.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iocgym",
        description="Environments, agents and benchmarks of H. Yin's thesis (EPFL/IST 2018).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("envs", help="list the registered environments")
    p.set_defaults(func=cmd_envs)

    p = sub.add_parser("agents", help="list the registered agents and their protocols")
    p.add_argument("--protocol", help="only agents implementing this protocol")
    p.set_defaults(func=cmd_agents)

    data = sub.add_parser("data", help="datasets: info, download, generate")
    dsub = data.add_subparsers(dest="data_command", metavar="ACTION")
    dsub.required = True
    p = dsub.add_parser("info", help="which datasets are available and where")
    p.set_defaults(func=cmd_data_info)
    p = dsub.add_parser("download", help="download a dataset into the data home")
    p.add_argument("dataset", choices=["uji"], help="dataset name")
    p.add_argument("--version", type=int, choices=[1, 2], default=2, help="UJI version (default 2)")
    p.add_argument("--url", help="override the download address (a mirror)")
    p.add_argument("--force", action="store_true", help="download again even if present")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_data_download)
    p = dsub.add_parser("generate", help="generate a dataset into the cache home (once; reused after)")
    p.add_argument("dataset", choices=["image-motion"], help="image-motion: letter images + Baxter joint motions (5.6.1)")
    p.add_argument("--n-per-char", type=int, default=1000, help="pairs per character (default 1000, as the thesis)")
    p.add_argument("--chars", help="characters to include (default: every single-stroke UJI v1 label)")
    p.add_argument("--seed", type=_seed, default=0, help="augmentation seed (default 0)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1; -1 = all cores)")
    p.add_argument("--augmenter", choices=["perturbation", "ensemble"], default="perturbation",
                   help="perturbation: sigma-lognormal perturbation of each original (default); ensemble: the "
                        "chapter-4 LognormalHandwritingModel fitted per character")
    p.add_argument("--refresh", action="store_true", help="generate again even if cached")
    p.add_argument("--out", help="also save the pairs to this .npz")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_data_generate)

    p = sub.add_parser("bench", help="run a benchmark (without NAME: list them)")
    p.add_argument("name", nargs="?", help="benchmark name")
    p.add_argument("--agents", help="comma-separated agent names (default: the benchmark's)")
    p.add_argument("--list-agents", action="store_true", help="list agents usable in this benchmark")
    p.add_argument("--quick", action="store_true", help="the small CI size")
    p.add_argument("--seed", type=_seed, default=0, help="master seed (default 0)")
    p.add_argument("--out", help="output folder (default results/NAME)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1; -1 = one per core)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="benchmark option override")
    p.add_argument("--part", help="run one part (or a comma list of parts) of a benchmark that has parts "
                                  "(same as --set part=NAME)")
    p.add_argument("--backend", choices=["serial", "loky", "ray"],
                   help="where the benchmark's work units run (default: serial for --jobs 1, else loky); "
                        "ray needs `pip install iocgym[ray]`")
    p.add_argument("--address", help="Ray cluster address (--backend ray; default: a local instance)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--dry-run", action="store_true",
                   help="check the options and agents as a run would, then stop before any work")
    p.add_argument("--describe", action="store_true",
                   help="print the benchmark's documentation (what it measures, its --set options, its files)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("demo", help="render a rollout of an environment to a GIF or MP4")
    p.add_argument("env_id", metavar="ENV_ID", help="environment id, e.g. iocgym/InvertedPendulum-v0")
    p.add_argument("--agent", help="a reinforcement-learning agent trained on the env first (sb3-ppo, sb3-sac, sb3-td3 "
                                   "or a plug-in's SB3Agent; quick budget)")
    p.add_argument("--load", metavar="DIR", help="a folder written by SB3Agent.save (instead of --agent)")
    p.add_argument("--timesteps", type=_positive, help="training budget for an SB3 --agent (default: its quick budget)")
    p.add_argument("--out", required=True, help="output file, .gif or .mp4")
    p.add_argument("--steps", type=int, default=200, help="at most this many steps (default 200)")
    p.add_argument("--seed", type=_seed, default=0, help="reset seed (default 0)")
    p.add_argument("--fps", type=int, default=20, help="frames per second (default 20)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("sweep", help="run a benchmark over agents x seeds x settings in parallel")
    p.add_argument("name", help="benchmark name")
    p.add_argument("--agents", help="comma-separated agent names, a cell each (default: a cell per default "
                                    "agent of the benchmark, or one run of its defaults)")
    p.add_argument("--seeds", default="0", help="comma-separated master seeds (default 0)")
    p.add_argument("--grid", action="append", metavar="KEY=V1,V2",
                   help="sweep a benchmark option over values (a JSON list [V1, V2] for values that are lists: "
                        "ensemble_sizes=[[5,50],[5]])")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="option common to every run")
    p.add_argument("--quick", action="store_true", help="the small CI size of each run")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--backend", choices=["serial", "loky", "ray"], help="default: serial for 1 job, else loky")
    p.add_argument("--address", help="Ray cluster address (ray backend; default: a local instance)")
    p.add_argument("--compare-serial", action="store_true", help="also run serially; print the speed-up")
    p.add_argument("--resume", action="store_true",
                   help="reuse the cells an earlier sweep into --out finished (their cell.json), run the rest")
    p.add_argument("--out", help="output folder (default results/sweep-NAME)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("serve", help="the studio web app: draw a symbol, run the human-likeness study")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument("--db", help="SQLite database (default <cache home>/studio/studio.sqlite)")
    p.add_argument("--admin-token", help="researcher token (default: a fresh random one, printed)")
    p.add_argument("--threads", type=int, default=8, help="server worker threads (default 8)")
    p.add_argument("--study-config", metavar="JSON", help="study created when the database has none (default: the thesis design)")
    p.add_argument("--assoc-vae", metavar="PT", help="AssocVAE checkpoint of the chapter 5 Draw backend (default: "
                   "$IOCGYM_ASSOC_VAE, else <cache home>/studio/assoc_vae.pt; `iocgym bench image-to-motion` saves one)")
    p.set_defaults(func=cmd_serve)

    study = sub.add_parser("study", help="the human-likeness study: analyze")
    ssub = study.add_subparsers(dest="study_command", metavar="ACTION")
    ssub.required = True
    p = ssub.add_parser("analyze", help="thesis 4.7.2.2 statistics of a studio database")
    p.add_argument("db", metavar="DB", help="the studio SQLite database")
    p.add_argument("--study", type=int, help="study id (default: the active study)")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (default 0.05)")
    p.add_argument("--delta", type=float, help="equivalence margin (default: one binomial sd, sqrt(c(1-c)/K))")
    p.add_argument("--no-machine", action="store_true", help="skip the machine observer")
    p.add_argument("--out", help="folder for study.md, study.json and fig4_17.png")
    p.set_defaults(func=cmd_study_analyze)
    return parser


def _format_warning(message, category, filename, lineno, line=None) -> str:
    """iocgym's own warnings as one line (``iocgym: warning: ...``); others in Python's format."""
    if Path(filename).resolve().is_relative_to(Path(__file__).resolve().parent):
        text = str(message)
        return f"iocgym: warning: {text.removeprefix('iocgym: ')}\n"  # a message that names iocgym itself
    return _python_format_warning(message, category, filename, lineno, line)


_python_format_warning = warnings.formatwarning


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.formatwarning = _format_warning
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader went away (`iocgym agents | head`): no traceback, and none at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (CLIError, ValueError, OSError) as exc:  # OSError: a path that cannot be read or written
        print(f"iocgym: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("iocgym: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
