"""``iocgym bench image-motion-data``: throughput of the 5.6.1 image / joint-motion generator.

Times :func:`iocgym.datasets.image_motion.build_image_motion` (UJI v1 single-stroke letters ->
iLQR joint motion -> 147 RBF coefficients -> FK pen path -> 28x28 image) on the same work with
1 worker and with ``--jobs`` workers (default 2), in pairs per second, and projects the time of
the full-size set (every single-stroke UJI v1 character x 1000 pairs, ~59,000 pairs; the thesis
has ~70,000). Two stages are timed separately:

* ``originals``: pairs of human samples only (letter -> iLQR -> RBF -> image);
* ``augmented``: the originals of a few writers (``writers``) each augmented to ``n_per_char``
  pairs per character by sigma-lognormal perturbation, which adds one lognormal extraction per
  original (:class:`~iocgym.datasets.image_motion.LognormalPerturbation`); the full-size set is
  ~1.6 % originals with ~60 augmentations each, close to this mix, so its rate is what the
  projection uses.

The UJI files are loaded and the worker pool is started once before timing. Each stage is timed
``repeats`` times with 1 and with N workers in turn, and the table gives the median (single runs
on this machine moved by up to 40 %). Wall times on a shared machine are inflated by other
processes (the last note gives the load average); the speed-up is a ratio from the same run.
Options (``--set key=value``): ``chars`` (default ``"aeoS2"``, quick ``"eo2"``), ``writers``
(comma-separated, of the augmented stage; default ``w01,w02``, quick ``w01``), ``n_per_char``
(pairs per character of the augmented stage; default 100, quick 30), ``repeats`` (default 3,
quick 1), ``uji_root``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note, name_list,
                                      refuse_agents, typed_options)

DESCRIPTION = "pairs/s of the 5.6.1 letter-image / Baxter joint-motion generator (1 vs N workers) and the full-size projection"
PROTOCOL = None
DEFAULT_AGENTS: list[str] = []
NO_AGENTS_REASON = "it times the image / joint-motion generator"
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
PARALLEL_UNITS = "generation workers (the throughput of 1 and of --jobs, at least 2, workers is measured)"
COLUMNS = ["stage", "workers", "pairs", "seconds", "pairs/s", "speed-up"]
_OPTIONS = {"chars", "n_per_char", "repeats", "uji_root", "writers"}
FULL_PER_CHAR = 1000


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Time the generator (see the module docstring).

    With ``config.dry_run``: the options checked (the writers against the UJI v1 files, which
    are read for that), then ``None`` before the worker pool starts.
    """
    from threadpoolctl import threadpool_limits

    from iocgym.datasets import image_motion as im
    from iocgym.datasets.uji import load_uji

    unknown = sorted(set(config.options) - _OPTIONS)
    if unknown:
        raise ValueError(f"unknown image-motion-data option(s) {unknown}; allowed: {sorted(_OPTIONS)}")
    options = typed_options("image-motion-data", config.options,
                            {"chars": str, "n_per_char": int, "repeats": int, "writers": str, "uji_root": str})
    refuse_agents("image-motion-data", config, NO_AGENTS_REASON)
    chars = options.get("chars", "eo2" if config.quick else "aeoS2")
    n_aug = options.get("n_per_char", 30 if config.quick else 100)
    writers = name_list("image-motion-data", "writers", options.get("writers", "w01" if config.quick else "w01,w02"),
                        "w01,w02")
    if not chars:
        raise ValueError("image-motion-data option chars must name at least one character, got ''")
    if n_aug < 1:  # else build_image_motion refuses it, after the originals stage
        raise ValueError(f"image-motion-data option n_per_char must be a positive integer, got {n_aug}")
    repeats = options.get("repeats", 1 if config.quick else 3)
    if repeats < 1:
        raise ValueError(f"image-motion-data option repeats must be a positive integer, got {repeats}")
    workers = max(2, config.n_jobs)  # BenchmarkConfig stores -1 as the core count
    if "uji_root" in options and not Path(options["uji_root"]).is_dir():
        raise ValueError(f"image-motion-data option uji_root: no folder {options['uji_root']!r} (the UJI v1 folder, "
                         "as `iocgym data download uji` writes it)")
    characters = load_uji(1, root=options.get("uji_root"))
    singles = im.single_stroke_characters(characters, chars)
    n_orig = {c: sum(1 for s in singles if s.label == c) for c in chars}
    n_orig_per_char = min(n_orig.values())
    known = sorted({c.writer for c in characters})
    if not writers or set(writers) - set(known):
        raise ValueError(f"image-motion-data option writers: unknown UJI v1 writer(s) {sorted(set(writers) - set(known))}; available: {', '.join(known)}")
    few = [c for c in characters if c.writer in set(writers)]
    n_few = len(im.single_stroke_characters(few, chars))
    if config.dry_run:
        return None
    rows: list[dict[str, Any]] = []
    rates: dict[tuple[str, int], float] = {}
    from joblib import Parallel, delayed

    Parallel(n_jobs=workers, backend="loky")(delayed(abs)(i) for i in range(workers))  # start the pool
    stages = [("originals", characters, n_orig_per_char), ("augmented", few, n_aug)]
    for stage, source, per_char in stages:
        seconds: dict[int, list[float]] = {1: [], workers: []}
        for _ in range(repeats):  # 1 and N workers in turn, so a slow spell of the machine hits both
            for n_jobs in (1, workers):
                with threadpool_limits(1), Timer() as t:
                    pairs = im.build_image_motion(source, n_per_char=per_char, chars=chars, seed=config.seed,
                                                  n_jobs=n_jobs, progress=config.progress)
                seconds[n_jobs].append(t.seconds)
        for n_jobs in (1, workers):
            median = float(np.median(seconds[n_jobs]))
            rates[stage, n_jobs] = len(pairs) / median
            rows.append({"stage": stage, "workers": n_jobs, "pairs": len(pairs), "seconds": median,
                         "pairs/s": rates[stage, n_jobs], "speed-up": rates[stage, n_jobs] / rates[stage, 1]})
    all_labels = {c.label for c in im.single_stroke_characters(characters)}
    full = len(all_labels) * FULL_PER_CHAR
    rate = rates["augmented", workers]
    notes = [
        f"seconds: median of {repeats} run(s) per stage and worker count, 1 and {workers} workers in turn",
        f"characters {chars}; originals stage: {n_orig_per_char} UJI samples per character; augmented stage: "
        f"{n_few} originals of writer(s) {','.join(writers)} augmented to {n_aug} pairs per character",
        f"full size: {len(all_labels)} single-stroke characters x {FULL_PER_CHAR} = {full} pairs; projected "
        f"{full / rate / 3600:.2f} h with {workers} workers at the augmented rate ({rate:.1f} pairs/s)"
        + (f" (--quick: {len(pairs)} pairs of {len(chars)} characters, too few to project from; the full-size "
           "run's rate is in the README)" if config.quick else ""),
        machine_note(),  # with the load average: above the core count, other jobs inflated the wall times
    ]
    result = BenchmarkResult("image-motion-data", rows, COLUMNS, notes)
    return finish(result, config.out, echo=True)
