"""The ``iocgym`` command: environments, agents, datasets and benchmarks.

User mistakes (unknown names, bad options, corrupt files) print one line ``iocgym: error: ...``
on stderr and exit with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence


class CLIError(Exception):
    """A user mistake reported as one line with exit code 2."""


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
    width = max((len(s.name) for s in specs), default=0)
    for s in specs:
        origin = "" if s.source == "iocgym" else f" (from {s.source})"
        print(f"{s.name:<{width}}  {', '.join(s.protocols):<28} {s.description}{origin}")
    return 0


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


def cmd_bench(args: argparse.Namespace) -> int:
    from iocgym.benchmarks import BENCHMARKS, get_benchmark
    from iocgym.benchmarks.common import BenchmarkConfig

    if args.name is None:
        from importlib import import_module

        for name, module in sorted(BENCHMARKS.items()):
            print(f"{name:<24} {getattr(import_module(module), 'DESCRIPTION', '')}")
        return 0
    module = get_benchmark(args.name)
    protocol = getattr(module, "PROTOCOL", None)
    protocols = (protocol,) if isinstance(protocol, str) else tuple(protocol or ())
    if args.list_agents:
        from iocgym.agents import agent_specs

        for s in agent_specs():
            if not protocols or set(protocols) & set(s.protocols):
                print(f"{s.name:<24} {', '.join(s.protocols):<28} {s.description}")
        return 0
    agents = None
    if args.agents:
        from iocgym.agents import get_spec

        agents = [a.strip() for a in args.agents.split(",") if a.strip()]
        for a in agents:
            spec = get_spec(a)
            if protocols and not set(protocols) & set(spec.protocols):
                raise CLIError(
                    f"agent {a!r} implements none of {', '.join(protocols)}, which benchmark {args.name!r} needs"
                )
    out = Path(args.out) if args.out else Path("results") / args.name
    config = BenchmarkConfig(
        out=out, quick=args.quick, seed=args.seed, agents=agents, progress=not args.quiet,
        n_jobs=args.jobs, options=_parse_set(args.set or []),
    )
    module.run(config)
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

    data = sub.add_parser("data", help="datasets: info, download")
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

    p = sub.add_parser("bench", help="run a benchmark (without NAME: list them)")
    p.add_argument("name", nargs="?", help="benchmark name")
    p.add_argument("--agents", help="comma-separated agent names (default: the benchmark's)")
    p.add_argument("--list-agents", action="store_true", help="list agents usable in this benchmark")
    p.add_argument("--quick", action="store_true", help="the small CI size")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--out", help="output folder (default results/NAME)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="benchmark option override")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CLIError, ValueError, FileNotFoundError) as exc:
        print(f"iocgym: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("iocgym: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
