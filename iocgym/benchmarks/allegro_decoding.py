"""``iocgym bench allegro-decoding``: decoding a learned letter cost into Allegro finger motion (3.6.2).

The pipeline of Fig. 3.10-3.13:

1. **Encode** (Alg. 1): :class:`~iocgym.agents.structured_cost_ioc.StructuredCostIOC` learns
   the structured cost of the letter "e" from the single-stroke UJI Pen Characters v1 samples
   (all writers; the thesis does not say which "e" data it used — LASA's ``heee`` holds three
   joined e's, so UJI's isolated "e" is the closer match), scaled to ``scale`` metres on the
   paper and expressed relative to the pen's start point.
2. **Decode** (Alg. 2): :class:`~iocgym.agents.cem_trajectory_optimizer.CEMTrajectoryOptimizer`
   searches RBF trajectories of the 12 tripod joints (thumb, index, middle), initialized as
   straight lines in joint space (constant at the start grasp) with the start fixed by
   nullspace sampling, 15 samples per iteration. The cost of a rollout is the learned cost of
   the pen-tip path ``kappa(y_t)`` in the paper plane, plus a pen-height term that keeps the
   tip pressed ``press_depth`` into the paper, a joint-limit penalty and a smoothness
   (squared second difference) term. kappa is only evaluated, as in the thesis.
   By default a second row decodes with the Gauss-Newton subspace CEM (beyond the thesis;
   ``CEMTrajectoryOptimizer(preconditioner="gauss-newton", preconditioner_rank=1e-5)``): the
   same 15-sample CEM run only in the span of the 24 stiff eigendirections of the residuals'
   finite-difference Gauss-Newton metric at the start (the pen-tip and pen-height terms; the 84
   directions only the smoothness term sees stay on the straight line). It converges within
   ~240 iterations, to the best decode in that subspace (``decode_subspace=false`` drops it).
   Opt-in (``--set decode_preconditioner=gauss-newton``): another row decodes with the
   full-dimensional preconditioned variant (the metric re-estimated every 50 iterations).
   Neither is the thesis's plain decoder (docs/allegro-decoding/convergence.md); metric
   rollouts are counted as iterations in their extra columns, and Fig. 3.12 shows every curve.
   The decode of 1000 iterations is chaotic under floating-point differences (near-argmax
   weights), so ``decoder_seeds`` (5; quick 2) plain decodes of the same learned cost are run
   and a row gives their medians (a note lists each); the first seed's is the executed one.
3. **Execute**: the decoded joint trajectory runs as servo targets in ``AllegroPenWriting-v0``
   with real paper contact; the written trace is compared with the decoded reference
   ``kappa(y_t)`` (RMSE at paper scale) and the contact ratio is reported.

4. **Cursive word on the arm** (Fig. 3.14): ``KukaAllegroWriting-v0`` writes a word (UJI
   letters of one writer joined, "allegro"; LASA's ``heee`` in ``--quick``) with the hand
   on the KUKA, once on a fixed board and once on a board a "human" tilts; trace error in
   the current board frame and contact ratio.

Options (``--set key=value``): :data:`FULL` (``--quick``: :data:`QUICK`; ``iocgym bench
allegro-decoding --describe`` lists both). Files: ``table.md``, ``table.csv``,
``fig3_12_decoding_cost.png`` (cost per iteration of every decoder), ``fig3_13_joint_motion.png``
(the decoded joint trajectories), ``fig3_14_word.png`` (the word on the fixed and the tilted
board), ``allegro_e_trace.png`` (the written "e" against the decoded reference) and, where
rendering works, ``allegro_e_frames.png``.
"""

from __future__ import annotations

from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

from typing import Any, Callable

import numpy as np

from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note, refuse_agents,
                                      typed_options)

DESCRIPTION = "Fig. 3.12-3.13: decode the learned 'e' cost into Allegro tripod finger motion (Alg. 2) and write it"
PROTOCOL = None
DEFAULT_AGENTS: list[str] = []
NO_AGENTS_REASON = "it decodes a learned cost with its own CEM optimizers"
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)

COLUMNS = [
    "task", "letter", "n_demos", "encode_iters", "encode_s", "decode_iters", "samples", "final_cost",
    "iters_to_5pct", "iters_to_95pct_drop", "ms_per_iter", "decoded_vs_learned_rmse_mm", "exec_rmse_mm", "contact_ratio",
]
# extra columns when a preconditioned decoder runs (the subspace one by default, or decode_preconditioner)
PRECOND_COLUMNS = ["search_dims", "cost_at_300", "precond_rollouts", "iters_to_5pct_incl_precond",
                   "iters_to_plain_final_incl_precond"]
SUBSPACE_TASK = "Allegro hand, decoded (Gauss-Newton subspace CEM)"
WORDS = ("heee", "allegro")  # the words KukaAllegroWritingEnv writes (option ``word``)

# n_samples and n_basis are the decoder's (the encoder keeps the thesis's 15 samples and 9 RBFs)
FULL = {"scale": 0.02, "horizon": 50, "encode_iters": 150, "decode_iters": 1000, "n_samples": 15,
        "n_basis": 9, "exec_steps": 200, "press_depth": 0.0005, "word": "allegro", "word_steps": 700,
        "tilt_deg": 10.0,
        # plain decodes of the same learned cost with this many decoder seeds (the first is the one
        # executed): the 1000-iteration decode is chaotic under floating point, so the medians over
        # seeds are the numbers to compare across machines
        "decoder_seeds": 5,
        # decoder (Alg. 2) settings, overridable with --set for the convergence study of
        # docs/allegro-decoding/convergence.md; see CEMTrajectoryOptimizer for their meaning
        "decode_eta": 30.0, "decode_eig_floor": 1e-3, "decode_eig_floor_decay": 0.99,
        "decode_covariance": "full", "decode_init_var": 0.002,
        # opt-in: also decode with the Gauss-Newton-preconditioned CEM (a second row and curve;
        # docs/allegro-decoding/convergence.md, "Preconditioned CEM"); "none" keeps plain Alg. 2 only
        "decode_preconditioner": "none", "decode_pre_damping": 20.0, "decode_pre_refresh": 50,
        "decode_pre_damping_shrink": 0.3, "decode_pre_damping_min": 0.02, "decode_pre_eig_floor": 0.017,
        "decode_pre_eig_floor_decay": 0.975,
        # on by default: also decode with the Gauss-Newton subspace CEM (the preconditioned CEM
        # restricted to the metric's stiff directions, no refresh; a row and a curve of their own;
        # convergence.md, "Subspace search"); false keeps the other rows only
        "decode_subspace": True, "decode_sub_rank": 1e-5, "decode_sub_damping": 0.2,
        "decode_sub_eig_floor": 0.017, "decode_sub_eig_floor_decay": 0.965}
QUICK = {**FULL, "encode_iters": 40, "decode_iters": 150, "exec_steps": 120, "word": "heee", "word_steps": 150,
         "decoder_seeds": 2}


def _refresh_option(value: Any) -> Any:
    """``decode_pre_refresh``: a period, a list of iterations, or never (``0``, ``none``, JSON
    ``null``); anything else goes to the optimizer's check as it is (``[]``, ``""`` and ``{}`` are
    refused there, not read as never)."""
    never = value is None or (isinstance(value, str) and value.lower() in ("none", "null", "never", "0"))
    return None if never or (isinstance(value, (int, float)) and not isinstance(value, bool) and value == 0) else value


def _minimum_jerk(tau: np.ndarray) -> np.ndarray:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def uji_letter_demos(label: str = "e", scale: float = 0.02, horizon: int = 50) -> np.ndarray:
    """Single-stroke UJI v1 samples of ``label`` as ``(N, horizon, 2)`` paths in metres.

    Each sample is centred and scaled so its larger side is ``scale``, lightly smoothed
    (Gaussian, sigma = 1 sample), traversed along its arc length with a minimum-jerk time law
    (UJI has no timing), and expressed relative to its start point (the pen's start on the paper).
    """
    from iocgym.datasets import load_uji, resample_curve
    from iocgym.datasets.letters import normalize_character, smooth_strokes

    chars = [c for c in load_uji(1, labels=[label]) if c.n_strokes == 1]
    if len(chars) < 3:
        raise ValueError(f"UJI v1 has only {len(chars)} single-stroke {label!r} samples; need at least 3")
    progress = _minimum_jerk(np.linspace(0.0, 1.0, horizon))
    demos = []
    for c in chars:
        stroke = smooth_strokes(normalize_character(c.strokes, size=scale), sigma=1.0)[0]
        dense = resample_curve(stroke, 1000)
        idx = progress * (len(dense) - 1)
        path = np.stack([np.interp(idx, np.arange(len(dense)), dense[:, k]) for k in range(2)], axis=1)
        demos.append(path - path[0])
    return np.stack(demos)


def _press_start(env: Any, depth: float) -> np.ndarray:
    """Tripod joints (action order) near the reference grasp whose pen tip is ``depth`` into the paper.

    Damped Gauss-Newton on kappa's height with a finite-difference Jacobian, keeping the
    in-plane tip position.
    """
    from iocgym.envs import allegro_model as am
    from iocgym.envs.allegro_pen_writing import _TRIPOD_JOINTS

    q = am.reference_qpos()[_TRIPOD_JOINTS].copy()
    target = env.kappa_tripod(q).copy()
    target[2] = am.PEN_TIP_RADIUS - depth
    for _ in range(50):
        x = env.kappa_tripod(q)
        err = target - x
        if np.linalg.norm(err) < 1e-7:
            break
        J = np.stack([(env.kappa_tripod(q + 1e-6 * e) - x) / 1e-6 for e in np.eye(len(q))], axis=1)
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(3), err)
    return q


def _iters_to_within(curve: np.ndarray, fraction: float = 0.05) -> int:
    """First iteration after which the cost stays within ``fraction`` of its final value (log-aware)."""
    final = curve[-1]
    band = np.abs(curve - final) <= fraction * abs(final)
    outside = np.flatnonzero(~band)
    return int(outside[-1] + 1) if outside.size else 0


def _iters_to_drop(curve: np.ndarray, fraction: float = 0.95) -> int:
    """First iteration after which the cost stays below ``c_0 - fraction (c_0 - c_final)``."""
    level = curve[0] - fraction * (curve[0] - curve[-1])
    outside = np.flatnonzero(curve > level)
    return int(outside[-1] + 1) if outside.size else 0


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the pipeline (see the module docstring); with ``config.dry_run`` the options are
    checked, then ``None`` before the UJI samples are read."""
    from threadpoolctl import threadpool_limits

    # The CEM's covariance updates are small (~100 x 100) eigendecompositions, which a
    # multi-threaded BLAS only slows down (badly so when the cores are shared).
    with threadpool_limits(limits=1):
        return _run(config)


def _run(config: BenchmarkConfig) -> BenchmarkResult | None:
    from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer
    from iocgym.agents.structured_cost_ioc import StructuredCostIOC
    from iocgym.envs import allegro_model as am
    from iocgym.envs.allegro_pen_writing import _TRIPOD_JOINTS, AllegroPenWritingEnv

    p = _options(config)
    if config.dry_run:
        return None
    rng = np.random.default_rng(config.seed)
    demos = uji_letter_demos("e", p["scale"], p["horizon"])

    with Timer() as t_enc:
        model = StructuredCostIOC(n_basis=9, n_samples=15, n_iter=p["encode_iters"],
                                  random_state=rng.integers(2**31)).fit(demos)
    reference = model.reference_

    env = AllegroPenWritingEnv(horizon=p["exec_steps"], render_mode="rgb_array")
    start = _press_start(env, p["press_depth"])
    tip0 = env.kappa_tripod(start)
    lo, hi = am.JOINT_RANGES[_TRIPOD_JOINTS, 0], am.JOINT_RANGES[_TRIPOD_JOINTS, 1]
    kappa, task_cost, joint_cost, residuals = decoding_costs(env.kappa_tripod, model, tip0, lo, hi, p["press_depth"])

    # eta = 30 and a slow floor decay (0.99) keep exploring for longer than the optimizer's
    # defaults (10, 0.97): on this 108-dimensional search they end ~50x lower (0.12 vs 7.5 at
    # 700 iterations, seed 2). With 15 samples in 108 dimensions the refitted covariance has
    # rank <= 14, so the search is driven by the eigenvalue floor; faster floor decays stall
    # higher, and none of the CEM variants of docs/allegro-decoding/convergence.md (smoothing,
    # elite sets, diagonal/whitened/Jacobian-aligned bases, success-adapted floors, mirrored
    # samples, warm start) plateaus within 300 iterations at an equal or lower cost.
    decoder_seed = rng.integers(2**31)
    common = dict(n_basis=p["n_basis"], n_samples=p["n_samples"], n_iter=p["decode_iters"],
                  init_var=p["decode_init_var"], eta=p["decode_eta"], covariance_type=p["decode_covariance"],
                  random_state=decoder_seed)

    def decode_plain(seed: int) -> tuple[Any, float]:
        opt = CEMTrajectoryOptimizer(**{**common, "random_state": seed}, eig_floor=p["decode_eig_floor"],
                                     eig_floor_decay=p["decode_eig_floor_decay"])
        with Timer() as t:
            opt.optimize(task_cost, start=start, kappa=kappa, horizon=p["horizon"], joint_cost=joint_cost)
        return opt, t.seconds

    # the executed decode, then more plain decoder seeds (drawn apart from the main stream)
    seed_runs = [decode_plain(decoder_seed)]
    seed_runs += [decode_plain(int(s)) for s in
                  np.random.default_rng([config.seed, 3120]).integers(2**31, size=int(p["decoder_seeds"]) - 1)]
    optimizer = seed_runs[0][0]
    decoders = [("Allegro hand, decoded", optimizer, seed_runs[0][1])]
    if p["decode_preconditioner"] == "gauss-newton":
        # the preconditioned variant of Alg. 2 (same samples, weights, refit and floor, run in the
        # whitened coordinates of the Gauss-Newton metric; same decoder seed as the plain run)
        pre = CEMTrajectoryOptimizer(
            **common, eig_floor=p["decode_pre_eig_floor"], eig_floor_decay=p["decode_pre_eig_floor_decay"],
            preconditioner="gauss-newton", preconditioner_damping=p["decode_pre_damping"],
            preconditioner_refresh=_refresh_option(p["decode_pre_refresh"]),
            preconditioner_damping_shrink=p["decode_pre_damping_shrink"],
            preconditioner_damping_min=p["decode_pre_damping_min"])
        with Timer() as t_pre:
            pre.optimize(task_cost, start=start, kappa=kappa, horizon=p["horizon"], joint_cost=joint_cost,
                         residuals=residuals)
        decoders.append(("Allegro hand, decoded (Gauss-Newton-preconditioned CEM)", pre, t_pre.seconds))
    if p["decode_subspace"]:
        # the same preconditioned CEM in the span of the metric's stiff directions only (those the
        # task residuals see; the smoothness-only ones stay on the straight line), metric kept
        sub = CEMTrajectoryOptimizer(
            **common, eig_floor=p["decode_sub_eig_floor"], eig_floor_decay=p["decode_sub_eig_floor_decay"],
            preconditioner="gauss-newton", preconditioner_damping=p["decode_sub_damping"],
            preconditioner_rank=p["decode_sub_rank"])
        with Timer() as t_sub:
            sub.optimize(task_cost, start=start, kappa=kappa, horizon=p["horizon"], joint_cost=joint_cost,
                         residuals=residuals)
        decoders.append((SUBSPACE_TASK, sub, t_sub.seconds))

    rows, curves, executed = [], [], []
    plain_final = float(optimizer.history_["cost_at_mean"][-1])
    for task, opt, seconds in decoders:
        decoded = opt.task_trajectory_  # (T, 3), relative to the start tip in x-y
        joints = opt.trajectory_  # (T, 12)
        curve = np.asarray(opt.history_["cost_at_mean"], dtype=np.float64)
        trace, contact, frames, exec_rmse = _execute(env, am, _TRIPOD_JOINTS, start, opt, p["exec_steps"], config.seed)
        learned_rmse = float(np.sqrt(np.mean(np.sum((decoded[:, :2] - reference) ** 2, axis=1))))
        row = {
            "task": task, "letter": "e (UJI v1)", "n_demos": len(demos), "encode_iters": model.n_iter_,
            "encode_s": t_enc.seconds, "decode_iters": opt.n_iter_, "samples": p["n_samples"],
            "final_cost": float(opt.cost_), "iters_to_5pct": _iters_to_within(curve),
            "iters_to_95pct_drop": _iters_to_drop(curve), "ms_per_iter": 1000 * seconds / max(opt.n_iter_, 1),
            "decoded_vs_learned_rmse_mm": 1000 * learned_rmse, "exec_rmse_mm": 1000 * exec_rmse,
            "contact_ratio": float(np.mean(contact)),
        }
        if len(decoders) > 1:
            row["search_dims"] = int(opt.preconditioner_rank_)
        if opt.preconditioner is not None:
            row.update(_precond_counts(opt, curve, plain_final, p))
        rows.append(row)
        curves.append((task, opt))
        executed.append((decoded, trace, joints, frames))
    decoded, trace, joints, frames = executed[0]
    env.close()
    seed_stats = _seed_stats(seed_runs) if len(seed_runs) > 1 else {}
    if seed_stats:
        rows.append({"task": f"Allegro hand, decoded: median of {len(seed_runs)} decoder seeds", "letter": "e (UJI v1)",
                     "n_demos": len(demos), "encode_iters": model.n_iter_, "decode_iters": optimizer.n_iter_,
                     "samples": p["n_samples"], **{k: float(np.median(v)) for k, v in seed_stats.items()}})

    notes = _notes(p, config, optimizer, plain_final, seed_stats, len(decoders))
    columns = list(COLUMNS)
    if len(decoders) > 1:
        columns += PRECOND_COLUMNS
    word_rows, word_traces = _word_rows(p, config.seed)
    rows = rows + word_rows
    result = BenchmarkResult("allegro-decoding", rows, columns, notes)
    config.out.mkdir(parents=True, exist_ok=True)
    result.files.extend(_plots(config.out, optimizer, demos, reference, decoded, trace, joints, frames, curves,
                               executed[1:], [o for o, _ in seed_runs[1:]]))
    result.files.append(_word_plot(config.out, word_traces))
    return finish(result, config.out)


def _options(config: BenchmarkConfig) -> dict[str, Any]:
    """The run's settings (quick or full defaults, then the options), every one checked before any work."""
    from iocgym.agents.cem_trajectory_optimizer import check_gauss_newton_settings, check_preconditioner_rank

    unknown = set(config.options) - set(FULL)
    if unknown:
        raise ValueError(f"unknown allegro-decoding option(s) {sorted(unknown)}; allowed: {sorted(FULL)}")
    # a refresh may be a list of iterations, a rank an int (count) or a float (threshold): not typed by default
    schema = {k: v for k, v in FULL.items() if k not in ("decode_pre_refresh", "decode_sub_rank")}
    p = {**(QUICK if config.quick else FULL), **typed_options("allegro-decoding", config.options, schema)}
    refuse_agents("allegro-decoding", config, NO_AGENTS_REASON)
    opt = "allegro-decoding option"
    # the Kuka word env needs >= 2 steps (word_steps); CEM needs >= 2 samples and >= 1 iteration
    for key in ("horizon", "exec_steps", "word_steps", "n_samples"):
        if p[key] < 2:
            raise ValueError(f"{opt} {key} must be an integer >= 2, got {p[key]}")
    for key in ("n_basis", "encode_iters", "decode_iters"):
        if p[key] < 1:
            raise ValueError(f"{opt} {key} must be a positive integer, got {p[key]}")
    if p["scale"] <= 0:
        raise ValueError(f"{opt} scale must be positive (m), got {p['scale']}")
    if p["press_depth"] < 0:
        raise ValueError(f"{opt} press_depth must be >= 0 (m), got {p['press_depth']}")
    if p["word"] not in WORDS:  # KukaAllegroWritingEnv's words, else refused there after the decodes
        raise ValueError(f"{opt} word must be one of {', '.join(WORDS)}, got {p['word']!r}")
    if p["decode_covariance"] not in ("full", "diag"):
        raise ValueError(f"{opt} decode_covariance must be 'full' or 'diag' (the optimizer's covariance_type), "
                         f"got {p['decode_covariance']!r}")
    if p["decode_eta"] < 0:
        raise ValueError(f"{opt} decode_eta must be a number >= 0, got {p['decode_eta']!r}")
    if p["decode_init_var"] <= 0:
        raise ValueError(f"{opt} decode_init_var must be positive, got {p['decode_init_var']!r}")
    if not p["decode_eig_floor"] > 0 or not 0 < p["decode_eig_floor_decay"] <= 1:
        raise ValueError(f"{opt} decode_eig_floor must be > 0 and decode_eig_floor_decay in (0, 1], got "
                         f"{p['decode_eig_floor']!r} and {p['decode_eig_floor_decay']!r}")
    if p["decode_preconditioner"] not in ("none", "gauss-newton"):
        raise ValueError(f"{opt} decode_preconditioner must be 'none' or 'gauss-newton', got {p['decode_preconditioner']!r}")
    if not isinstance(p["decode_subspace"], bool):
        raise ValueError(f"{opt} decode_subspace must be true or false, got {p['decode_subspace']!r}")
    check_preconditioner_rank(p["decode_sub_rank"], f"{opt} decode_sub_rank", allow_none=False)  # before the decodes
    if p["decode_subspace"]:
        if not p["decode_sub_damping"] > 0:
            raise ValueError(f"{opt} decode_sub_damping must be a positive finite number, got {p['decode_sub_damping']!r}")
        if not p["decode_sub_eig_floor"] > 0 or not 0 < p["decode_sub_eig_floor_decay"] <= 1:
            raise ValueError(f"{opt} decode_sub_eig_floor must be > 0 and decode_sub_eig_floor_decay in (0, 1], got "
                             f"{p['decode_sub_eig_floor']!r} and {p['decode_sub_eig_floor_decay']!r}")
    # checked even with the preconditioner off, so a typo is not silently ignored
    check_gauss_newton_settings(p["decode_pre_damping"], _refresh_option(p["decode_pre_refresh"]), p["decode_pre_damping_shrink"],
                                p["decode_pre_damping_min"], prefix=f"{opt} decode_pre_")
    if not p["decode_pre_eig_floor"] > 0 or not 0 < p["decode_pre_eig_floor_decay"] <= 1:
        raise ValueError(f"{opt} decode_pre_eig_floor must be > 0 and decode_pre_eig_floor_decay in (0, 1], got "
                         f"{p['decode_pre_eig_floor']!r} and {p['decode_pre_eig_floor_decay']!r}")
    if int(p["decoder_seeds"]) != p["decoder_seeds"] or p["decoder_seeds"] < 1:
        raise ValueError(f"{opt} decoder_seeds must be a positive integer, got {p['decoder_seeds']!r}")
    return p


def decoding_costs(tripod_kinematics: Callable[[np.ndarray], np.ndarray], model: Any, tip0: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, press_depth: float) -> tuple[Callable, Callable, Callable, Callable]:
    """The decoding problem of Alg. 2 on the hand (3.6.2): the tripod's forward kinematics relative to the
    start tip in x-y, the task cost (the learned eq. 3.6 cost of the pen path plus a stiff pen-height
    term at the press depth), the joint cost (limits, accelerations) and their residuals for the
    Gauss-Newton metric (task_cost(X) + joint_cost(Y) = sum r^2).

    ``tripod_kinematics``: ``(n, T, 12) -> (n, T, 3)`` pen-tip positions (the env's ``kappa_tripod``);
    ``model``: a fitted :class:`~iocgym.agents.structured_cost_ioc.StructuredCostIOC` (``reference_``,
    ``precisions_``, ``trajectory_cost``); ``tip0``: the start's tip; ``lo`` / ``hi``: the joint limits.
    """
    from iocgym.envs import allegro_model as am

    z_press = am.PEN_TIP_RADIUS - press_depth
    z_precision = 1.0 / 0.0005**2

    def kappa(Y: np.ndarray) -> np.ndarray:
        return tripod_kinematics(Y) - tip0 * np.array([1.0, 1.0, 0.0])

    def task_cost(X: np.ndarray) -> np.ndarray:
        return model.trajectory_cost(X[..., :2]) + 0.5 * z_precision * np.sum((X[..., 2] - z_press) ** 2, axis=1)

    def joint_cost(Y: np.ndarray) -> np.ndarray:
        violation = np.maximum(lo - Y, 0.0) + np.maximum(Y - hi, 0.0)
        accel = np.diff(Y, n=2, axis=1)
        return 1e6 * np.sum(violation**2, axis=(1, 2)) + 1e2 * np.sum(accel**2, axis=(1, 2))

    def residuals(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Residuals with task_cost(X) + joint_cost(Y) = sum r^2 (for the Gauss-Newton metric)."""
        n = X.shape[0]
        chol = np.linalg.cholesky(model.precisions_)  # Lambda_t = C_t C_t^T
        r_xy = np.sqrt(0.5) * np.einsum("tde,ntd->nte", chol, X[..., :2] - model.reference_).reshape(n, -1)
        r_z = np.sqrt(0.5 * z_precision) * (X[..., 2] - z_press)
        r_lim = 1e3 * (np.maximum(lo - Y, 0.0) + np.maximum(Y - hi, 0.0)).reshape(n, -1)
        r_acc = 10.0 * np.diff(Y, n=2, axis=1).reshape(n, -1)
        return np.concatenate([r_xy, r_z, r_lim, r_acc], axis=1)

    return kappa, task_cost, joint_cost, residuals


def _notes(p: dict[str, Any], config: BenchmarkConfig, optimizer: Any, plain_final: float,
           seed_stats: dict[str, list[float]], n_decoders: int) -> list[str]:
    """The table's notes: the settings and what each column and extra row means."""
    notes = [
        f"letter 'e' at {1000 * p['scale']:.0f} mm on paper; encode {p['encode_iters']} CEM iterations, decode "
        f"{p['decode_iters']} iterations x {p['n_samples']} samples{' (--quick sizes)' if config.quick else ''}",
        "exec_rmse_mm: executed pen trace (simulated, with paper contact) vs the decoded reference kappa(y_t)",
        "iters_to_5pct: first iteration after which the decoding cost at the proposal mean stays within 5% of its final "
        "value; iters_to_95pct_drop: first iteration after which it stays below initial - 95% of (initial - final). "
        "The learned cost's minimum is near 0 (the reference itself), so the relative 5% band keeps shrinking as "
        "the decoder improves; the second column is the scale-free convergence measure. A least-squares reference "
        "optimum of the same decoding objective (Gauss-Newton with finite-difference Jacobians) is ~0.005"
        + (f", so the CEM (final proposal-mean cost {plain_final:.3g}) is still descending at {optimizer.n_iter_} "
           "iterations: the tail is limited by the isotropic eigenvalue floor that drives the rank-deficient (15 "
           "samples, 108 dimensions) search on a cost whose curvature spans ~1e-5..1e6 "
           "(docs/allegro-decoding/convergence.md)"
           if plain_final > 0.005 else
           f"; the CEM reaches it (final proposal-mean cost {plain_final:.3g}) within {optimizer.n_iter_} iterations"),
        f"decoder: eta {p['decode_eta']:g}, eig_floor {p['decode_eig_floor']:g} x init_var {p['decode_init_var']:g}, "
        f"floor decay {p['decode_eig_floor_decay']:g}/iteration, {p['decode_covariance']} covariance",
        f"KukaAllegroWriting-v0 rows (Fig. 3.14): the word written by the arm carrying the hand, {p['word_steps']} steps of "
        f"10 ms, with the board fixed and tilted by a 'human' (+/-{p['tilt_deg']:g} deg, 4 s period) the arm is not told "
        "about; exec_rmse_mm there is the pen trace in the current board frame vs the word path",
        machine_note(),
    ]
    if seed_stats:
        notes.insert(-1, "decoder seeds (plain Alg. 2, the same learned cost and settings; the first is the executed row's): "
                     + "; ".join(f"{k} " + " / ".join(f"{x:.4g}" for x in v) for k, v in seed_stats.items()))
    if p["decode_subspace"]:
        notes.insert(-1, (
            "Gauss-Newton subspace CEM row: the preconditioned variant of Alg. 2 (15 samples, eq. 3.15 weights, "
            "eq. 3.16 refit, eigenvalue floor) run only in the span of the top search_dims eigendirections of "
            "M = 2 J^T J + damping / init_var at the straight-line start, J the forward-difference Jacobian of the "
            f"cost's residuals through kappa: the eigenvalues of 2 J^T J above {p['decode_sub_rank']:g} x the largest "
            "(the directions the pen-tip, pen-height and limit terms see; below them only the smoothness term acts, "
            "and those directions stay on the straight line). Metric never re-estimated; damping "
            f"{p['decode_sub_damping']:g}, floor {p['decode_sub_eig_floor']:g} x s0 decaying "
            f"{p['decode_sub_eig_floor_decay']:g}/iteration. Its final cost is the best decode in that subspace, "
            "not the full problem's optimum (~0.005)"))
    if p["decode_preconditioner"] == "gauss-newton":
        notes.insert(-1, (
            "Gauss-Newton-preconditioned CEM row: a preconditioned variant of Alg. 2, not the thesis's plain one: "
            "the same 15 samples, eq. 3.15 weights, eq. 3.16 refit and eigenvalue floor, run in the whitened "
            "coordinates u = L^T (theta - theta_c) of M = 2 J^T J + damping / init_var = L L^T, J the "
            "forward-difference Jacobian of the cost's residuals through kappa (kappa only evaluated), "
            f"re-estimated at the proposal mean every {p['decode_pre_refresh']} iterations with the damping "
            f"x{p['decode_pre_damping_shrink']:g} each time (damping {p['decode_pre_damping']:g} down to "
            f"{p['decode_pre_damping_min']:g}, floor "
            f"{p['decode_pre_eig_floor']:g} x s0 decaying {p['decode_pre_eig_floor_decay']:g}/iteration)"))
    if n_decoders > 1:
        notes.insert(-1, (
            f"search_dims: dimensions the CEM searches (all {optimizer.preconditioner_rank_} nullspace coordinates "
            "for the plain decoder); cost_at_300: cost at the proposal mean after 300 iterations (n/a when the "
            "decode runs fewer); precond_rollouts: rollouts spent on the metric "
            f"({optimizer.preconditioner_rank_ + 1} per Jacobian + the start's cost); "
            "iters_to_5pct_incl_precond adds those spent before that iteration, in units of one CEM iteration "
            f"({p['n_samples']} samples + the mean); iters_to_plain_final_incl_precond: first iteration (same "
            "units) after which the cost stays below the plain decoder's final cost"))
    return notes


def _seed_stats(runs: list[tuple[Any, float]]) -> dict[str, list[float]]:
    """Per decoder seed: final cost, iterations to the 5 % band and to 95 % of the drop, ms per iteration."""
    curves = [np.asarray(o.history_["cost_at_mean"], dtype=np.float64) for o, _ in runs]
    return {"final_cost": [float(o.cost_) for o, _ in runs],
            "iters_to_5pct": [float(_iters_to_within(c)) for c in curves],
            "iters_to_95pct_drop": [float(_iters_to_drop(c)) for c in curves],
            "ms_per_iter": [1000 * t / max(o.n_iter_, 1) for o, t in runs]}


def _execute(env: Any, am: Any, tripod: Any, start: np.ndarray, opt: Any, n_exec: int, seed: int):
    """Run the decoded joints as servo targets with paper contact; returns trace, contact, frames, RMSE."""
    decoded, joints = opt.task_trajectory_, opt.trajectory_
    settle = 30
    phase_exec = np.linspace(0.0, 1.0, n_exec)
    targets = np.stack([np.interp(phase_exec, opt.phase_, joints[:, j]) for j in range(joints.shape[1])], axis=1)
    q_full = am.reference_qpos()
    q_full[tripod] = start
    env.reset(seed=seed, options={"qpos": q_full})
    for _ in range(settle):  # hold the start to settle
        if env.step(env.joints_to_action(start))[2]:
            raise RuntimeError("the Allegro episode ended while the hand held its start pose (pen through the paper "
                               "or a non-finite simulation)")
    origin = env.pen_tip_position()[:2] - decoded[0, :2]
    trace, contact, frames = [], [], []
    for k in range(n_exec):
        _, _, terminated, _, info = env.step(env.joints_to_action(targets[k]))
        trace.append(env.pen_tip_position()[:2] - origin)
        contact.append(info["contact"])
        if k % max(1, n_exec // 6) == 0:
            frames.append(env.render())
        if terminated:  # the env ends an episode whose pen went through the paper: score what was written
            break
    trace = np.array(trace)
    wanted = np.stack([np.interp(phase_exec, opt.phase_, decoded[:, j]) for j in range(2)], axis=1)[: len(trace)]
    return trace, contact, frames, float(np.sqrt(np.mean(np.sum((trace - wanted) ** 2, axis=1))))


def _precond_counts(opt: Any, curve: np.ndarray, plain_final: float, p: dict[str, Any]) -> dict[str, Any]:
    """Convergence of the preconditioned decoder with the metric's rollouts counted as iterations."""
    per_iter = p["n_samples"] + 1  # rollouts of one CEM iteration (samples + the mean)
    jac = opt.whitening_.shape[0] + 1  # rollouts of one forward-difference Jacobian (all p coordinates)
    refreshes = np.asarray(opt.preconditioner_refreshes_, dtype=int)

    def incl(it: int) -> float:  # iteration index plus the metric rollouts spent up to it
        return it + (1 + jac * (1 + np.sum(refreshes <= it))) / per_iter

    below = np.flatnonzero(curve > plain_final)
    it_plain = int(below[-1] + 1) if below.size else 0
    it5 = _iters_to_within(curve)
    cost_at_300 = float(curve[300]) if len(curve) > 300 else float("nan")  # n/a in shorter (quick) decodes
    return {"cost_at_300": cost_at_300, "precond_rollouts": int(opt.n_preconditioner_evals_),
            "iters_to_5pct_incl_precond": round(float(incl(it5)), 1),
            "iters_to_plain_final_incl_precond": round(float(incl(it_plain)), 1)}


def _word_rows(p: dict[str, Any], seed: int) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    """Write the word with KukaAllegroWriting-v0, board fixed and tilted (Fig. 3.14)."""
    from iocgym.envs.kuka_allegro_writing import KukaAllegroWritingEnv

    rows, traces = [], {}
    for tilt in (None, {"amplitude_deg": p["tilt_deg"], "period": 4.0, "axis": [1.0, 0.0, 0.0]}):
        env = KukaAllegroWritingEnv(word=p["word"], horizon=p["word_steps"], tilt=tilt)
        env.reset(seed=seed)
        errors, contact, tips = [], [], []
        for _ in range(p["word_steps"]):
            _, _, terminated, _, info = env.step(np.zeros(3))
            errors.append(info["tracking_error"])
            contact.append(info["contact"])
            tips.append(info["pen_tip"][:2])
            if terminated:
                break
        traces["target"] = env.word_path
        traces["tilted" if tilt else "fixed"] = np.array(tips)
        env.close()
        rows.append({
            "task": "KUKA + Allegro, " + ("board tilted" if tilt else "board fixed"), "letter": f"{p['word']!r} (word)",
            "exec_rmse_mm": 1000 * float(np.sqrt(np.mean(np.square(errors)))), "contact_ratio": float(np.mean(contact)),
        })
    return rows, traces


def _word_plot(out, traces: dict[str, np.ndarray]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 2.6))
    ax.plot(1000 * traces["target"][:, 0], 1000 * traces["target"][:, 1], "k--", lw=1, label="word path")
    ax.plot(1000 * traces["fixed"][:, 0], 1000 * traces["fixed"][:, 1], "b", lw=1, label="written, board fixed")
    ax.plot(1000 * traces["tilted"][:, 0], 1000 * traces["tilted"][:, 1], "r", lw=1, label="written, board tilted")
    ax.set_aspect("equal")
    ax.set_xlabel("board x (mm)")
    ax.set_ylabel("board y (mm)")
    ax.set_title("Fig. 3.14: the KUKA + Allegro writing a cursive word")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3)
    fig.tight_layout()
    path = out / "fig3_14_word.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _variant_style(task: str) -> tuple[str, str]:
    """Legend name and colour of a decoder variant's curves."""
    return ("Gauss-Newton subspace", "tab:purple") if task == SUBSPACE_TASK else ("Gauss-Newton-preconditioned", "tab:red")


def _plots(out, optimizer, demos, reference, decoded, trace, joints, frames, curves=(), extra=(), others=()) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    samples = np.asarray(optimizer.history_["cost_samples"], dtype=np.float64)
    mean = np.asarray(optimizer.history_["cost_at_mean"], dtype=np.float64)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    it = np.arange(1, len(samples) + 1)
    finite = np.where(np.isfinite(samples), samples, np.nan)
    for j in range(finite.shape[1]):
        ax.plot(it, np.log(finite[:, j]), lw=0.5, alpha=0.6,
                label="sample costs (plain Alg. 2, one curve each)" if j == 0 else None)
    for k, o in enumerate(others):
        m = np.asarray(o.history_["cost_at_mean"], dtype=np.float64)
        ax.plot(np.arange(len(m)), np.log(m), color="0.45", lw=1, ls="--",
                label=(f"proposal mean, {len(others)} other decoder seed{'s' if len(others) > 1 else ''}"
                       if k == 0 else None))
    ax.plot(np.arange(len(mean)), np.log(mean), "k", lw=2, label="proposal mean (plain Alg. 2)")
    for task, opt in list(curves)[1:]:
        name, color = _variant_style(task)
        m = np.asarray(opt.history_["cost_at_mean"], dtype=np.float64)
        s = np.asarray(opt.history_["cost_samples"], dtype=np.float64)
        ax.plot(np.arange(1, len(s) + 1), np.log(np.nanmin(np.where(np.isfinite(s), s, np.nan), axis=1)),
                color=color, lw=0.5, alpha=0.5, label=f"best sample ({name})")
        ax.plot(np.arange(len(m)), np.log(m), color=color, lw=2, label=f"proposal mean ({name})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("ln cost")
    ax.set_title(f"Fig. 3.12: decoding the 'e' cost ({finite.shape[1]} samples per iteration)")
    ax.legend()
    fig.tight_layout()
    files.append(out / "fig3_12_decoding_cost.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = [f"{f} j{k}" for f in ("thumb", "index", "middle") for k in range(4)]
    for j in range(joints.shape[1]):
        ax.plot(optimizer.phase_, joints[:, j], label=names[j], lw=1.2)
    ax.set_xlabel("phase")
    ax.set_ylabel("joint angle (rad)")
    ax.set_title("Fig. 3.13: tripod joint motion writing 'e'")
    ax.legend(ncol=3, fontsize=6)
    fig.tight_layout()
    files.append(out / "fig3_13_joint_motion.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    for i, d in enumerate(demos):
        ax.plot(1000 * d[:, 0], 1000 * d[:, 1], color="0.8", lw=0.8, label="UJI v1 demonstrations" if i == 0 else None)
    ax.plot(1000 * reference[:, 0], 1000 * reference[:, 1], "b--", label="learned reference")
    ax.plot(1000 * decoded[:, 0], 1000 * decoded[:, 1], "g", label="decoded kappa(y), plain Alg. 2")
    ax.plot(1000 * trace[:, 0], 1000 * trace[:, 1], "r", lw=1, label="written (simulated), plain Alg. 2")
    for (task, _), (dec_x, trace_x, _, _) in zip(list(curves)[1:], extra):  # the other decoders, if run
        name, color = _variant_style(task)
        ax.plot(1000 * dec_x[:, 0], 1000 * dec_x[:, 1], color=color, ls=":", label=f"decoded, {name}")
        ax.plot(1000 * trace_x[:, 0], 1000 * trace_x[:, 1], color=color, lw=1, alpha=0.7, label=f"written, {name}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title("'e' by the Allegro tripod: decoded and written (Fig. 3.12-3.13)", fontsize=9)
    ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    files.append(out / "allegro_e_trace.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    if frames:
        import imageio.v2 as imageio

        files.append(out / "allegro_e_frames.png")
        imageio.imwrite(files[-1], np.concatenate(frames, axis=1))
    return files
