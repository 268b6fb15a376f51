"""Mail delivery Tables 4.1 and 4.2 (thesis 4.7.3.2 D, Fig. 4.24-4.25, 4.28): the proposed adaptive
mode policy vs the multi-mode cloner on ``iocgym/BaxterMailDelivery-v0``.

Training: the 12 demonstrations of 4.7.3.2 A (4 per mode, a new layout each,
:func:`~iocgym.datasets.mail_delivery.mail_delivery_demonstrations`). The proposed approach
(:class:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy`) finds the modes by the
random-trees clustering (1,000 trees), fits 10 time-varying quadratic cost-to-go models per mode
and filters the mode belief with the thesis's ``T`` (eq. 4.16); the baseline
(:class:`~iocgym.agents.baselines.tpgmm.MultiModeCloner`) groups by K-means (best of 500) and
follows the most likely TP-GMM every step. Clusters are matched to the true modes by the
Hungarian assignment on the training labels (used for this naming only: a user names the clusters
so that the designed ``T`` refers to the right ones). The demonstrations are time-aligned on four
events seen in every demonstration (suction on, lift, the lowest point of the carry, suction
off; the lowest point is found in the trajectory itself).

Both controllers get the same observation: the end-effector position, the AR-tag frames as the
camera reports them, except that the mail frame is held at the pose it had when the suction
engaged (the "mail location" frame of 4.7.3.2; the carried mail's tag moves with the hand and would
make the hand chase itself), and the time.

* **Table 4.1**: for each intended mode, ``trials`` random layouts (5 in the thesis; ``trials_50``
  more, beyond the thesis) with robot motor noise (``motor_noise`` x torque limits, per step) and
  the target mailbox moved mid-task (at ``move_phase`` of the mean duration, by ``move_dist`` m in
  a random direction that keeps it on the table and apart from the other boxes). Success = the
  executed mode (via area passed and box) is the intended one.
* **Table 4.2**: all 3 x 3 combinations of the robot's initial mode R and a simulated person's
  intended mode H (the env's ``human`` option). Success = the executed mode is H when H is
  compatible with the area already passed (same via area as R), else R (4.7.3.2 D). The person
  is chosen by ``person`` (a preset of the ``human_*`` options in :data:`PERSONS`; any
  ``human_*`` option given explicitly overrides it):

  - ``"gives-up"`` (default): a person who guides the way they would demonstrate *in space and
    time* and lets go when the robot resists. ``human_guide="plan"``: the pull goes towards where
    the person's own demonstration of mode H is at that moment - the demonstrator's motion in
    this layout at the mean demonstrated pace (:func:`person_plan`: its events put on the mean
    event times of the 12 demonstrations). ``human_redirect="approach"``: once an area other than
    H's has been passed the person pulls straight to 10 cm above H's mailbox ("aiming to redirect
    the delivery to mailbox-0") instead of dragging the mail back through their own area;
    ``human_after_visit``: only once an area has been visited, from ``human_delay`` = 0.15 s after
    the mean lowest point of the carry. A firm grip (``human_stiffness`` 3000 N/m, at most
    ``human_force`` 100 N), and the person lets go after the arm has resisted with >=
    ``human_give_up_force`` 50 N for ``human_give_up_time`` 0.4 s (the env's give-up rule: "the
    robot chooses to ignore the guidance"; once the robot yields the resistance vanishes and the
    person guides on with little force, "it does not require much effort"). With it the robot
    uses ``evidence_outlier`` = 4 (default): an outlier component of every local model's
    observation model (:class:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy`), so that
    a hand dragged towards mailbox 0 after the orange area - far from both modes 1 and 2 - is not
    read as evidence for mode 1, the one merely less far (mailboxes 0, 1, 2 lie in a row beyond
    the areas). And the arm is compliant while a person is around: ``robot_stiffness_42`` = 900
    N/m (default; the env's 1500 N/m tracking stiffness stays for Table 4.1, which has no person;
    Baxter is series-elastic).
  - ``"persistent"`` (the earlier default; ``--set person=persistent --set evidence_outlier=none
    --set robot_stiffness_42=none``): a pull of 300 N/m, at most 40 N, for 2 s from 0.3 s after
    the mean lowest point, towards the point ``human_lookahead`` m ahead on the person's path
    (``human_guide="path"``: pure pursuit of the demonstrator's path, after the via dip once an
    area has been passed - the person redirects the delivery to H's mailbox the way they
    demonstrated it, 4.7.3.2 A, Fig. 4.26-4.27; ``"key_point"``: straight towards H's next key
    point; ``"trajectory"``: that path at the demonstrator's own pace from the area visit).
    Measured on seed 0: every hold and same-mode cell 5/5, the two yield cells R1 H2 and R2 H1 0/5
    (35/45, ``docs/mail-delivery/tables/person-persistent/``): the 40 N pull deflects the 1500 N/m
    arm 2.5-3.8 cm while the two modes' predictions are already 3-8 cm apart; and pure pursuit
    pulls *forward* along H's path, which is evidence for the faster mode 2, so R2 H1 does not
    yield even with 80-120 N (tuning seeds).

  ``robot_stiffness_42`` (N/m, ``None`` = the env's 1500 N/m) sets the Table 4.2 arm.
  ``evidence_velocity_weight`` / ``_deadzone`` / ``_project`` (default 0 / 0 / off) add the
  ``"direction"`` velocity evidence of
  :class:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy` (the footnote of 4.6: the push
  of the person seen as observed-minus-commanded velocity); it is off because no setting kept
  both the yields and the holds (a pull towards mailbox 0 after the orange area points where
  mode 1 would go from mode 2's path). ``transition_steps`` (default 100, the policy's) applies
  the thesis's ``T`` once per that many control steps. ``shrinkage`` (default 0.1) and
  ``time_window`` (default 2 phase steps) are the fit's covariance shrinkage and pooling window
  (:class:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy`); 0.5 and 0 generalize better
  to new layouts but gave no better Table 4.2 held out and a worse Table 4.1.
  ``cluster_min_samples_leaf`` (default 4; 3 until 2026-12-24) is the ``N_D^min`` of the fit's
  random-trees clustering, chosen on the clustering part of ``mail-delivery`` (16/20 perfectly
  clustered sets against 12/20 for 3) and on the clustering ARI of the tables' training sets of
  seeds 0-7 (the seed 3 and 6 tables with 3 had been seen).

  Every other default was chosen on the tuning seeds 1 and 2 (seed 0: 38/45; seeds 3-7: 38 / 41 /
  42 / 42 / 38; 239/270 pooled). The reported seed 0 and the held-out seeds 3-7 are not blind to
  the choice: three settings that had won on seeds 1-2 (``shrinkage=0.5, time_window=0``,
  ``transition_steps=400``, an intent gate) were rejected after runs on them. The settings tried,
  what each gave, and why the misses happen are in ``docs/mail-delivery/tables/README.md``.

Figures: ``fig_4_25_belief.png`` (belief over time of the proposed approach, and the mode the
cloner follows, Fig. 4.24-4.25), ``fig_4_28_cost.png`` (the learned cost over the workspace with
mode, time and height collapsed, Fig. 4.28), ``rollout_mode{m}.gif`` (full runs only, needs
offscreen rendering). Success rates of the 50-layout version come with Wilson 95 % intervals.
``rollouts.csv`` has one row per rollout (:data:`ROLLOUT_COLUMNS`: the table part, method, robot
and person mode, trial, layout seed, expected and executed mode, success, the first and last mode
the robot followed and how often it switched), so that misses can be told apart (a yield that
kept the robot's mode, a hold that switched, a delivery into no box; executed ``-1``), with the time
of the first switch and of the person letting go.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from iocgym.benchmarks import refuse_agent_problems
from iocgym.benchmarks.common import (
    BenchmarkConfig, BenchmarkResult, Timer, atomic_write_csv, finish, machine_note, progress, typed_options,
    wilson_interval,
)
from iocgym.benchmarks.mail_delivery import _match_groups

DESCRIPTION = "Mail delivery Tables 4.1 / 4.2 (4.7.3.2 D): adaptive mode policy (eq. 4.16) vs multi-mode cloner"
PROTOCOL = None
DEFAULT_AGENTS = ["adaptive-mode-policy", "multimode-cloner"]
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
_OPTION = "mail-delivery-tables option"  # how an option error begins
METHODS = {"adaptive-mode-policy": "Proposed Approach", "multimode-cloner": "Baseline"}  # agent -> method (table row)
THESIS_41 = {"Proposed Approach": ("5/5", "5/5", "4/5"), "Baseline": ("1/5", "0/5", "0/5")}
THESIS_42 = (("5/5", "5/5", "5/5"), ("5/5", "5/5", "4/5"), ("4/5", "5/5", "4/5"))  # rows H, columns R

PERSONS: dict[str, dict[str, Any]] = {
    # the default: guides at their own mean demonstrated pace, redirects straight to their box
    # once another area was passed, lets go when the robot resists
    "gives-up": {"human_guide": "plan", "human_redirect": "approach", "human_after_visit": True,
                 "human_stiffness": 3000.0, "human_force": 100.0, "human_delay": 0.15, "human_give_up_force": 50.0,
                 "human_give_up_time": 0.4},
    # the earlier default (opt-in: --set person=persistent): a 40 N pull along the person's path for 2 s
    "persistent": {"human_guide": "path", "human_redirect": None, "human_after_visit": False,
                   "human_stiffness": 300.0, "human_force": 40.0, "human_delay": 0.3, "human_give_up_force": None,
                   "human_give_up_time": 0.5},
}
"""Presets of the simulated person of Table 4.2 (option ``person``); an explicit ``human_*`` option
overrides its preset value."""

_FULL = {"trials": 5, "trials_50": 50, "trials_42": 5, "motor_noise": 0.02, "n_trees": 1000, "kmeans_init": 500,
         "train_horizon": 200, "n_per_mode": 4, "move_phase": 0.75, "move_dist": 0.05, "person": "gives-up",
         **PERSONS["gives-up"], "human_duration": 2.0, "human_lookahead": 0.1, "evidence_outlier": 4.0,
         "gif": True, "baseline_42": True, "robot_stiffness_42": 900.0, "evidence_velocity_weight": 0.0,
         "evidence_velocity_deadzone": 0.0, "evidence_velocity_project": False, "transition_steps": 100.0,
         "shrinkage": 0.1, "time_window": 2, "cluster_min_samples_leaf": 4}
_QUICK = {**_FULL, "trials": 1, "trials_50": 0, "trials_42": 1, "n_trees": 100, "kmeans_init": 50,
          "gif": False, "baseline_42": False}
OPTION_NAMES = frozenset(_FULL)
_NULLABLE = ("evidence_outlier", "robot_stiffness_42", "human_give_up_force", "human_redirect")
"""The ``--set`` options this benchmark takes (also taken by ``mail-delivery``'s ``tables`` part)."""


def _options(config: BenchmarkConfig) -> dict[str, Any]:
    opts = dict(_QUICK if config.quick else _FULL)
    unknown = set(config.options) - set(opts)
    if unknown:
        raise ValueError(f"unknown mail-delivery-tables option(s) {sorted(unknown)}; allowed: {sorted(opts)}")
    person = config.options.get("person", opts["person"])
    if not isinstance(person, str) or person not in PERSONS:
        raise ValueError(f"{_OPTION} person must be one of {sorted(PERSONS)}, got {person!r}")
    opts.update(PERSONS[person])  # the preset first: explicit human_* options override it
    opts.update(typed_options("mail-delivery-tables", config.options, _FULL, nullable=_NULLABLE))
    for k in _NULLABLE:
        if isinstance(opts[k], str) and opts[k].lower() in ("none", "null", "off"):
            opts[k] = None  # --set key=None (the CLI passes JSON null already as None)
    for k in ("trials", "trials_42", "n_trees", "kmeans_init", "train_horizon", "n_per_mode", "cluster_min_samples_leaf"):
        if int(opts[k]) != opts[k] or opts[k] < 1:
            raise ValueError(f"{_OPTION} {k} must be a positive integer, got {opts[k]!r}")
    if int(opts["trials_50"]) != opts["trials_50"] or opts["trials_50"] < 0:
        raise ValueError(f"{_OPTION} trials_50 must be a non-negative integer, got {opts['trials_50']!r}")
    if opts["human_guide"] not in ("path", "key_point", "trajectory", "plan"):
        raise ValueError(f"{_OPTION} human_guide must be 'path', 'key_point', 'trajectory' or 'plan', got {opts['human_guide']!r}")
    for k in ("motor_noise", "move_dist", "human_stiffness", "human_force", "human_delay", "human_duration",
              "human_lookahead"):
        if not (np.isfinite(float(opts[k])) and float(opts[k]) >= 0):
            raise ValueError(f"{_OPTION} {k} must be finite and >= 0, got {opts[k]!r}")
    for k in ("evidence_velocity_weight", "evidence_velocity_deadzone"):
        if not (np.isfinite(float(opts[k])) and float(opts[k]) >= 0):
            raise ValueError(f"{_OPTION} {k} must be finite and >= 0, got {opts[k]!r}")
    gu = opts["human_give_up_force"]
    if gu is not None and not (np.isfinite(float(gu)) and float(gu) >= 0):
        raise ValueError(f"{_OPTION} human_give_up_force must be None or a force >= 0 (N), got {gu!r}")
    if not (np.isfinite(float(opts["human_give_up_time"])) and float(opts["human_give_up_time"]) >= 0):
        raise ValueError(f"{_OPTION} human_give_up_time must be finite and >= 0 (s), got {opts['human_give_up_time']!r}")
    if opts["human_redirect"] not in (None, "approach"):
        raise ValueError(f"{_OPTION} human_redirect must be None or 'approach', got {opts['human_redirect']!r}")
    if opts["human_redirect"] is not None and opts["human_guide"] != "plan":
        raise ValueError(f"{_OPTION} human_redirect goes with human_guide='plan'")
    if not isinstance(opts["human_after_visit"], (bool, np.bool_)):
        raise ValueError(f"{_OPTION} human_after_visit must be a bool, got {opts['human_after_visit']!r}")
    ko = opts["evidence_outlier"]
    if ko is not None and not (np.isfinite(float(ko)) and float(ko) > 0):
        raise ValueError(f"{_OPTION} evidence_outlier must be None or a positive cost (nats), got {ko!r}")
    if not (np.isfinite(float(opts["transition_steps"])) and float(opts["transition_steps"]) > 0):
        raise ValueError(f"{_OPTION} transition_steps must be a positive number of control steps, got {opts['transition_steps']!r}")
    k42 = opts["robot_stiffness_42"]
    if k42 is not None and not (np.isfinite(float(k42)) and float(k42) > 0):
        raise ValueError(f"{_OPTION} robot_stiffness_42 must be None or a positive stiffness (N/m), got {k42!r}")
    if not 0.0 < float(opts["move_phase"]) < 1.0:
        raise ValueError(f"{_OPTION} move_phase must lie in (0, 1), got {opts['move_phase']!r}")
    if not 0.0 <= float(opts["shrinkage"]) <= 1.0:
        raise ValueError(f"{_OPTION} shrinkage must lie in [0, 1], got {opts['shrinkage']!r}")
    if int(opts["time_window"]) != opts["time_window"] or opts["time_window"] < 0:
        raise ValueError(f"{_OPTION} time_window must be a non-negative integer (phase steps), got {opts['time_window']!r}")
    return opts


def demonstration_events(states: np.ndarray, frames: np.ndarray, events: np.ndarray, near: float = 0.04) -> np.ndarray:
    """``(N, 4)`` phases of suction on, lift, the lowest point of the carry, suction off.

    ``events`` are the recorded ``(grasp, lift, release)`` phases; the lowest point (the via
    "stamp" dip) is the minimum height, between lift and release, among the samples within ``near``
    m (in the plane) of one of the two area tags (frames 1 and 2), else over the middle of the carry.
    """
    from iocgym.core.frames import to_frames

    z = states[:, :, 2]
    n, h = z.shape
    idx = np.arange(h)[None]
    carry = (idx > events[:, 1:2] * (h - 1)) & (idx < events[:, 2:3] * (h - 1))
    d = np.linalg.norm(to_frames(states, frames)[:, :, 1:3, :2], axis=-1).min(axis=-1)
    mask = carry & (d < near)
    span = events[:, 2:3] - events[:, 1:2]
    middle = (idx > (events[:, 1:2] + 0.15 * span) * (h - 1)) & (idx < (events[:, 1:2] + 0.75 * span) * (h - 1))
    mask = np.where(mask.any(axis=1, keepdims=True), mask, middle)
    dip = np.argmin(np.where(mask, z, np.inf), axis=1) / (h - 1)
    return np.column_stack([events[:, 0], events[:, 1], dip, events[:, 2]])


def filter_timing(n_local: int = 240, n_modes: int = 3, repeats: int = 100, batches: int = 21,
                  seed: int = 0) -> dict[str, float]:
    """Micro-benchmark (microseconds per call) of one eq. 4.16 update over ``n_local`` local models:
    ``"grouped"``: ``n_local`` models in ``n_modes`` modes (eq. 4.9 soft minimum per mode, then the
    update with the thesis ``T``); ``"per-model"``: every local model a mode, dense random ``T``.
    The median over ``batches`` batches of the mean time of ``repeats`` calls (a batch keeps the
    timer's resolution out of the number; the median keeps a stray scheduler pause out)."""
    import time

    from iocgym.agents.mode_filter import ModeFilter, mode_costs

    rng = np.random.default_rng(seed)
    J = rng.uniform(0, 50, size=n_local)
    groups = np.repeat(np.arange(n_modes), int(np.ceil(n_local / n_modes)))[:n_local]
    f3 = ModeFilter("thesis" if n_modes == 3 else "uniform", n_modes=n_modes)
    fk = ModeFilter(rng.dirichlet(np.ones(n_local), size=n_local))
    out = {}
    for name, fn in (("grouped", lambda: f3.update(mode_costs(J, groups, n_modes=n_modes))), ("per-model", lambda: fk.update(J))):
        fn()
        per_call = []
        for _ in range(batches):
            t0 = time.perf_counter()
            for _ in range(repeats):
                fn()
            per_call.append((time.perf_counter() - t0) / repeats)
        out[name] = float(np.median(per_call)) * 1e6
    return out


def person_plan(layout, mode: int, event_times: np.ndarray, duration: float, dt: float) -> np.ndarray:
    """``(K, 3)`` the simulated person's own timed way of doing ``mode`` in ``layout`` (the env's
    ``human`` ``guide="plan"``, one goal per step of ``dt``): the demonstrator's motion without
    jitter (:func:`~iocgym.datasets.mail_delivery.demonstrate`), time-warped piecewise linearly so
    that its suction on, lift, lowest point at the via area and suction off fall on
    ``event_times`` (s) and its end on ``duration`` - the person keeps their mean demonstrated pace
    (the mean event times of the 12 demonstrations)."""
    from iocgym.datasets.mail_delivery import MODE_VIA, VIA_RADIUS, demonstrate

    ev = np.asarray(event_times, dtype=float)
    if ev.shape != (4,) or not np.all(np.diff(np.concatenate([[0.0], ev, [duration]])) > 0):
        raise ValueError(f"event_times must be 4 increasing times in (0, duration), got {event_times!r}")
    d = demonstrate(layout, int(mode), rng=0, jitter=0.0, height_jitter=0.0, reach_time=(2.0, 2.0),
                    carry_time=(4.0, 4.0), dwell_time=(0.3, 0.3), dt=0.01)
    via = layout.positions[MODE_VIA[int(mode)]]
    near = d.grasp & (np.linalg.norm(d.pos[:, :2] - via[:2], axis=1) < VIA_RADIUS)
    t_dip = float(d.t[int(np.argmin(np.where(near, d.pos[:, 2], np.inf)))])
    src = np.array([0.0, d.events["grasp"], d.events["lift"], t_dip, d.events["release"], float(d.t[-1])])
    dst = np.concatenate([[0.0], ev, [float(duration)]])
    tk = np.arange(int(np.ceil(duration / dt)) + 1) * dt
    tq = np.interp(tk, dst, src)
    return np.column_stack([np.interp(tq, d.t, d.pos[:, k]) for k in range(3)])


def _moved_box(layout, box: int, dist: float, rng: np.random.Generator) -> np.ndarray:
    """A new ``[x, y]`` for ``box`` at ``dist`` m in a random direction, inside the union of the
    boxes' sampling regions and at least 0.12 m from the other boxes (rejection sampling)."""
    from iocgym.datasets.mail_delivery import REGIONS

    lo = np.min([[REGIONS[f"box{b}"][0][0], REGIONS[f"box{b}"][1][0]] for b in range(3)], axis=0)
    hi = np.max([[REGIONS[f"box{b}"][0][1], REGIONS[f"box{b}"][1][1]] for b in range(3)], axis=0)
    P = layout.positions[3:, :2]
    for _ in range(1000):
        a = rng.uniform(0, 2 * np.pi)
        xy = P[box] + dist * np.array([np.cos(a), np.sin(a)])
        others = np.delete(P, box, axis=0)
        if np.all(xy >= lo) and np.all(xy <= hi) and np.min(np.linalg.norm(others - xy, axis=1)) >= 0.12:
            return xy
    return P[box].copy()


class _Controller:
    """Drives a policy with ``step(ee, frames, time, dt) -> (target, grasp, mode)`` in the env."""

    def __init__(self, policy, mode_of_group: np.ndarray):
        self.policy = policy
        self.mode_of_group = mode_of_group

    def rollout(self, env, reset_options: dict[str, Any], seed: int, initial_group: int,
                record: bool = False) -> dict[str, Any]:
        from iocgym.envs.baxter_mail_delivery import OBS_INDEX, frames_from_observation

        obs, info = env.reset(seed=seed, options=reset_options)
        self.policy.reset(int(initial_group))
        dt = env.unwrapped.dt
        latched = None
        followed, frames_png = [], []
        done = False
        while not done:
            F = frames_from_observation(obs)
            if obs[OBS_INDEX["holding"]][0] > 0.5:  # hold the mail-location frame while carrying
                latched = F[0].copy() if latched is None else latched
                F[0] = latched
            else:
                latched = None
            target, grasp, g = self.policy.step(obs[OBS_INDEX["ee_pos"]], F, float(obs[OBS_INDEX["time"]][0]), dt)
            followed.append(int(self.mode_of_group[g]))
            obs, _, term, trunc, info = env.step(np.append(target, 1.0 if grasp else -1.0).astype(np.float32))
            done = term or trunc
            if record and len(followed) % 5 == 0:
                frames_png.append(env.render())
        gave_up = getattr(env.unwrapped, "human_gave_up_step", None)
        out = {"executed": int(info["executed_mode"]), "followed": followed, "frames": frames_png,
               "layout": info["layout"], "dt": dt, "let_go_step": gave_up}
        hist = getattr(self.policy, "belief_history_", None)
        if hist is not None:
            # columns in the order of the true modes
            out["belief"] = np.array(hist)[:, [int(np.flatnonzero(self.mode_of_group == m)[0]) for m in range(3)]]
        return out


def training_demonstrations(seed: int, n_per_mode: int = 4, horizon: int = 200):
    """The training demonstrations of the run with master seed ``seed`` (4.7.3.2 A; the full
    run's ``n_per_mode`` and ``train_horizon``)."""
    from iocgym.datasets.mail_delivery import mail_delivery_demonstrations

    rng = np.random.default_rng(np.random.SeedSequence([seed, 4101]))
    return mail_delivery_demonstrations(n_per_mode=int(n_per_mode), seed=rng, horizon=int(horizon))


def _fit(config: BenchmarkConfig, opts: dict[str, Any], methods: list[str]):
    from iocgym.agents.adaptive_mode_policy import AdaptiveModePolicy
    from iocgym.agents.baselines.tpgmm import MultiModeCloner

    demos = training_demonstrations(config.seed, opts["n_per_mode"], opts["train_horizon"])
    labels = demos.labels["mode"]
    window = demos.extras["events"][:, [0, 2]]
    events = demonstration_events(demos.states, demos.frames, demos.extras["events"])
    with Timer() as t_p:
        prop = AdaptiveModePolicy(n_trees=int(opts["n_trees"]), random_state=config.seed, evidence_velocity="direction",
                                  transition_steps=float(opts["transition_steps"]),
                                  shrinkage=float(opts["shrinkage"]), time_window=int(opts["time_window"]),
                                  cluster_min_samples_leaf=int(opts["cluster_min_samples_leaf"]),
                                  evidence_velocity_weight=float(opts["evidence_velocity_weight"]),
                                  evidence_velocity_deadzone=float(opts["evidence_velocity_deadzone"]),
                                  evidence_velocity_project=bool(opts["evidence_velocity_project"]),
                                  evidence_outlier=None if opts["evidence_outlier"] is None
                                  else float(opts["evidence_outlier"])).fit(
            demos.states, demos.frames, demos.extras["duration"], window, demos.phase, events=events)
        gom = _match_groups(prop.labels_, labels)
        prop.relabel(gom)  # policy mode m = the cluster matched to true mode m
    from sklearn.metrics import adjusted_rand_score

    info = {"ari_proposed": adjusted_rand_score(labels, prop.labels_), "ari_cloner": float("nan"),
            "fit_proposed": t_p.seconds, "fit_cloner": 0.0, "demos": demos, "events": events}
    ctrl = {"Proposed Approach": (_Controller(prop, np.arange(3)), np.arange(3))}
    if "Baseline" in methods:
        with Timer() as t_c, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            clo = MultiModeCloner(3, n_init=int(opts["kmeans_init"]), random_state=config.seed).fit(
                demos.states, demos.frames, demos.extras["duration"], window, demos.phase)
        gom = _match_groups(clo.group_labels_, labels)
        info["ari_cloner"], info["fit_cloner"] = adjusted_rand_score(labels, clo.group_labels_), t_c.seconds
        ctrl["Baseline"] = (_Controller(clo, np.argsort(gom)), gom)
    return ctrl, prop, info


def agent_problem(name: str) -> str | None:
    """The tables compare their two methods only."""
    return None if name in METHODS else f"unknown agent {name!r} for mail-delivery-tables; allowed: {sorted(METHODS)}"


def _methods(config: BenchmarkConfig) -> list[str]:
    """The table's methods for ``config.agents`` (default both); a ValueError names an unknown agent."""
    agents = DEFAULT_AGENTS if config.agents is None else list(config.agents)
    refuse_agent_problems(agent_problem, agents)
    return [METHODS[a] for a in agents]


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Tables 4.1 and 4.2, the 50-layout version and the figures; writes ``table.md`` / ``table.csv``.

    With ``config.dry_run``: the options and agents checked, then ``None`` before any fit.
    """
    if config.dry_run:
        _options(config)
        _methods(config)
        return None
    return finish(run_tables(config), config.out)


def run_tables(config: BenchmarkConfig) -> BenchmarkResult:
    """The rollouts, rows, notes and figures of :func:`run`, without writing the tables (so another
    benchmark, e.g. ``mail-delivery``, can merge the rows as parts of its own table)."""
    import gymnasium

    import iocgym  # noqa: F401 - registers the environments
    from iocgym.datasets.mail_delivery import BOX_APPROACH, MODE_BOX, layout_from_options, sample_layout

    opts = _options(config)
    methods = _methods(config)
    ctrl, prop, finfo = _fit(config, opts, methods)
    env = gymnasium.make("iocgym/BaxterMailDelivery-v0", action_type="target", motor_noise=float(opts["motor_noise"]),
                         render_mode="rgb_array" if opts["gif"] else None, width=320, height=240)
    dt = env.unwrapped.dt
    D = float(np.mean(prop.durations_))
    move_step = int(round(float(opts["move_phase"]) * D / dt))
    ev_mean = finfo["events"].mean(axis=0)
    h_start = int(round((ev_mean[2] * D + float(opts["human_delay"])) / dt))
    h_stop = h_start + int(round(float(opts["human_duration"]) / dt))
    rng_eval = np.random.default_rng(np.random.SeedSequence([config.seed, 4102]))
    n41, n50, n42 = int(opts["trials"]), int(opts["trials_50"]), int(opts["trials_42"])
    seeds41 = rng_eval.integers(2**31, size=(3, n41 + n50))
    seeds42 = rng_eval.integers(2**31, size=(3, 3, n42))
    total = len(methods) * 3 * (n41 + n50) + 9 * n42 * (len(methods) if opts["baseline_42"] else 1)
    bar = iter(progress(range(total), config, "mail delivery rollouts", total=total))
    rows: list[dict[str, Any]] = []
    wins41 = {m: np.zeros((3, n41 + n50), dtype=bool) for m in methods}
    examples: dict[str, list[dict[str, Any]]] = {m: [] for m in methods}
    times: dict[str, float] = {m: 0.0 for m in methods}
    counts: dict[str, int] = {m: 0 for m in methods}
    records: list[dict[str, Any]] = []  # one per rollout: rollouts.csv
    for name in methods:
        c, _ = ctrl[name]
        for mode in range(3):
            for j in range(n41 + n50):
                s = int(seeds41[mode, j])
                lay = sample_layout(np.random.default_rng(s))
                xy = _moved_box(lay, mode, float(opts["move_dist"]), np.random.default_rng(s + 1))
                options = {"mode": mode, "layout": lay, "move_box": {"box": mode, "step": move_step, "to": xy}}
                with Timer() as t:
                    r = c.rollout(env, options, s, initial_group=int(np.flatnonzero(c.mode_of_group == mode)[0]),
                                  record=bool(opts["gif"]) and j == 0 and name == "Proposed Approach")
                times[name] += t.seconds
                counts[name] += 1
                wins41[name][mode, j] = r["executed"] == mode
                records.append(_record("Table 4.1" if j < n41 else f"Table 4.1, {n50} more layouts", name, mode, None,
                                       j if j < n41 else j - n41, s, mode, r))
                if j == 0:
                    examples[name].append(r)
                next(bar, None)
        w = wins41[name][:, :n41]
        rows.append({"part": "Table 4.1", "method": name, "row": f"{n41} layouts per mode",
                     **{f"col {k}": f"{int(w[k].sum())}/{n41}" for k in range(3)},
                     "total": f"{int(w.sum())}/{3 * n41}", "s / rollout": times[name] / max(counts[name], 1)})
    for name, vals in THESIS_41.items():
        if any(n == name for n in methods):
            rows.append({"part": "Table 4.1", "method": f"{name} (thesis)", "row": "5 layouts per mode",
                         **{f"col {k}": vals[k] for k in range(3)},
                         "total": f"{sum(int(v.split('/')[0]) for v in vals)}/15"})
    if n50:
        for name in methods:
            w = wins41[name][:, n41:]
            cells = {}
            for k in range(3):
                lo, hi = wilson_interval(int(w[k].sum()), n50)
                cells[f"col {k}"] = f"{w[k].mean():.2f} [{lo:.2f}, {hi:.2f}]"
            lo, hi = wilson_interval(int(w.sum()), w.size)
            rows.append({"part": f"Table 4.1, {n50} more layouts", "method": name, "row": "success rate [95% CI]",
                         **cells, "total": f"{w.mean():.2f} [{lo:.2f}, {hi:.2f}]"})
    # Table 4.2 ---------------------------------------------------------------------------------
    methods42 = methods if opts["baseline_42"] else [m for m in methods if m == "Proposed Approach"] or methods[:1]
    env42 = env
    if opts["robot_stiffness_42"] is not None:  # a more compliant arm for the interaction table
        env42 = gymnasium.make("iocgym/BaxterMailDelivery-v0", action_type="target",
                               motor_noise=float(opts["motor_noise"]), stiffness=float(opts["robot_stiffness_42"]))
    human_examples: dict[tuple[int, int], dict[str, Any]] = {}
    for name in methods42:
        c, _ = ctrl[name]
        grid = np.zeros((3, 3), dtype=int)  # [H, R]
        for R in range(3):
            for H in range(3):
                expected = table42_expected_mode(R, H)
                for j in range(n42):
                    s = int(seeds42[R, H, j])
                    human = person_options(opts, H, h_start, h_stop)
                    options = {"mode": R, "human": human}
                    if opts["human_guide"] == "plan":  # the person's timed plan needs the layout first
                        _, info0 = env42.reset(seed=s, options={"mode": R})
                        lay = layout_from_options(info0["layout"])
                        human["plan"] = person_plan(lay, H, ev_mean * D, D, dt)
                        if opts["human_redirect"] == "approach":  # straight to H's box, above it
                            human["plan_redirect"] = (lay.positions[MODE_BOX[H]] + [0.0, 0.0, BOX_APPROACH])[None]
                        options["layout"] = lay
                    r = c.rollout(env42, options, s, initial_group=int(np.flatnonzero(c.mode_of_group == R)[0]))
                    grid[H, R] += r["executed"] == expected
                    records.append(_record("Table 4.2", name, R, H, j, s, expected, r))
                    if j == 0 and name == "Proposed Approach":
                        human_examples[(R, H)] = r
                    next(bar, None)
        for H in range(3):
            rows.append({"part": "Table 4.2", "method": name, "row": f"H mode {H}",
                         **{f"col {R}": f"{grid[H, R]}/{n42}" for R in range(3)},
                         "total": f"{grid[H].sum()}/{3 * n42}"})
        rows.append({"part": "Table 4.2", "method": name, "row": "all", "col 0": "", "col 1": "", "col 2": "",
                     "total": f"{grid.sum()}/{9 * n42}"})
    for H in range(3):
        rows.append({"part": "Table 4.2", "method": "Proposed Approach (thesis)", "row": f"H mode {H}",
                     **{f"col {R}": THESIS_42[H][R] for R in range(3)},
                     "total": f"{sum(int(v.split('/')[0]) for v in THESIS_42[H])}/15"})
    env.close()
    if env42 is not env:
        env42.close()
    files = [_write_records(config, records)]
    files.append(_plot_beliefs(config, examples, human_examples, dt, move_step * dt, (h_start * dt, h_stop * dt)))
    files.append(_plot_cost(config, prop, examples, coarse=config.quick))
    if opts["gif"]:
        files += _write_gifs(config, examples.get("Proposed Approach", []))
    notes = _notes(config, opts, finfo, prop, move_step, D, h_start, h_stop, dt, (n41, n50, n42))
    columns = ["part", "method", "row", "col 0", "col 1", "col 2", "total", "s / rollout"]
    return BenchmarkResult(name="mail-delivery-tables", rows=rows, columns=columns, notes=notes, files=files)


def _notes(config: BenchmarkConfig, opts: dict[str, Any], finfo: dict[str, Any], prop: Any, move_step: int, D: float,
           h_start: int, h_stop: int, dt: float, trials: tuple[int, int, int]) -> list[str]:
    """The table's notes: the protocol of both tables, the person, the proposed policy's settings and
    the mode filter's measured update time."""
    n41, n50, n42 = trials
    notes = [
        "Table 4.1: cells are col k = intended mode k; Table 4.2: rows H = the person's intended mode, "
        "col R = the robot's initial mode (the thesis's layout); rollouts.csv: every rollout (layout seed, expected "
        "and executed mode, the modes the robot followed).",
        f"training: {len(finfo['demos'].labels['mode'])} demonstrations; clustering ARI vs true modes: random trees "
        f"{finfo['ari_proposed']:.2f} (proposed, {opts['n_trees']} trees), K-means {finfo['ari_cloner']:.2f} (cloner, "
        f"best of {opts['kmeans_init']}); fit {finfo['fit_proposed']:.1f} s / {finfo['fit_cloner']:.1f} s.",
        f"Table 4.1 disturbances: motor noise {opts['motor_noise']} x torque limits per step; the intended mode's "
        f"mailbox moved by {opts['move_dist']} m at step {move_step} ({opts['move_phase']} of the mean duration {D:.2f} s).",
        f"Table 4.2 person ('{opts['person']}' preset"
        + (", overridden" if any(opts[k] != PERSONS[opts["person"]][k] for k in PERSONS[opts["person"]]) else "")
        + f"): pull {opts['human_stiffness']:g} N/m (<= {opts['human_force']:g} N) "
        + {"path": f"towards the point {opts['human_lookahead']} m ahead on mode H's demonstrator path (after the via "
                   "dip once an area is passed)",
           "key_point": "towards mode H's next key point",
           "trajectory": "along mode H's demonstrator path at the demonstrator's pace",
           "plan": "towards where the person's own demonstration of H is at that time (mean demonstrated pace)"
                   + (", straight to 10 cm above H's box once another area was passed"
                      if opts["human_redirect"] == "approach" else "")}[opts["human_guide"]]
        + f" during steps [{h_start}, {h_stop}) (from {opts['human_delay']} s after the mean lowest point of the "
        "carry" + (", once an area was visited" if opts["human_after_visit"] else "") + ")"
        + (f"; lets go after {opts['human_give_up_time']:g} s of the arm resisting with >= "
           f"{opts['human_give_up_force']:g} N" if opts["human_give_up_force"] is not None else "")
        + "; success = executed mode is H if H uses the via area of R, else R; motor noise as in Table 4.1.",
        f"proposed: T = thesis [[1,0,0],[0,.8,.2],[0,.2,.8]] per {prop.transition_steps:g} control steps "
        f"({prop.transition_steps * dt:.2f} s), applied every step as T^(1/{prop.transition_steps:g}), initial belief {prop.initial_confidence} on the initial mode, evidence "
        f"'{prop.evidence}' (beta = {prop.evidence_scale}, evidence_reg = {prop._evidence_reg():g} m^2), covariance "
        f"shrinkage {prop.shrinkage}, R = {prop.control_cost}"
        + (f"; plus the 'direction' velocity evidence (w = {prop.evidence_velocity_weight:g} s/m, deadzone "
           f"{prop.evidence_velocity_deadzone:g} m/s, averaged over {prop.evidence_velocity_steps} step(s), "
           f"{'projected off the command' if prop.evidence_velocity_project else 'not projected'})"
           if prop.evidence_velocity_weight > 0 else "")
        + (f"; outlier component of the evidence kappa = {prop.evidence_outlier:g}" if prop.evidence_outlier is not None
           else "") + "."
        + (f" Table 4.2 arm stiffness {float(opts['robot_stiffness_42']):g} N/m." if opts["robot_stiffness_42"] is not None
           else ""),
    ]
    if config.quick:
        notes.append(f"--quick: trials={n41}, trials_50={n50}, trials_42={n42}, n_trees={opts['n_trees']}, "
                     f"kmeans_init={opts['kmeans_init']}, no GIF, no Table 4.2 baseline, coarse Fig. 4.28 grid "
                     "(full: 5, 50, 5, 1000, 500)")
    ft = filter_timing()
    notes.append(f"mode filter (eq. 4.16) one update over 240 local models: {ft['grouped']:.0f} us (3 modes x 80 models, "
                 f"soft minimum per mode + update), {ft['per-model']:.0f} us (240 modes, dense 240 x 240 T); "
                 "median of 21 batches of 100 calls, single process, measured in this run.")
    notes.append(machine_note())
    return notes


def table42_expected_mode(robot_mode: int, person_mode: int) -> int:
    """Table 4.2's success rule (4.7.3.2): the robot should follow the person's intended mode when it
    uses the via area of the robot's own mode (the area already passed when the person steps in), and
    hold its own mode when it does not."""
    from iocgym.datasets.mail_delivery import MODE_VIA

    return int(person_mode) if MODE_VIA[person_mode] == MODE_VIA[robot_mode] else int(robot_mode)


def person_options(opts: dict[str, Any], mode: int, start: int, stop: int) -> dict[str, Any]:
    """The env's ``human`` reset option of a Table 4.2 rollout: a person pulling towards ``mode`` during
    control steps ``[start, stop)``, as the benchmark's person options set it (see the module docstring)."""
    human = {"mode": mode, "start": start, "stop": stop, "stiffness": float(opts["human_stiffness"]),
             "max_force": float(opts["human_force"]), "guide": opts["human_guide"],
             "lookahead": float(opts["human_lookahead"])}
    if opts["human_after_visit"]:
        human["after_visit"] = True
    if opts["human_give_up_force"] is not None:
        human["give_up_force"] = float(opts["human_give_up_force"])
        human["give_up_time"] = float(opts["human_give_up_time"])
    return human


ROLLOUT_COLUMNS = ["part", "method", "robot_mode", "person_mode", "trial", "seed", "expected", "executed", "success",
                   "followed_first", "followed_last", "switches", "first_switch_s", "person_let_go_s"]
"""Columns of ``rollouts.csv``; ``first_switch_s`` is the time (s) of the first change of the followed
mode and ``person_let_go_s`` the time the simulated person let go (the give-up rule), blank when
it never happened."""


def _record(part: str, method: str, robot_mode: int, person_mode: int | None, trial: int, seed: int, expected: int,
            r: dict[str, Any]) -> dict[str, Any]:
    """One row of ``rollouts.csv``: the rollout's setting, outcome and the modes the robot followed."""
    followed = np.asarray(r["followed"], dtype=int)
    changes = np.flatnonzero(np.diff(followed))
    first_switch = f"{(changes[0] + 1) * r['dt']:.2f}" if changes.size else ""
    let_go = "" if r.get("let_go_step") is None else f"{r['let_go_step'] * r['dt']:.2f}"
    return {"part": part, "method": method, "robot_mode": robot_mode,
            "person_mode": "" if person_mode is None else person_mode, "trial": trial, "seed": seed,
            "expected": expected, "executed": r["executed"], "success": int(r["executed"] == expected),
            "followed_first": int(followed[0]), "followed_last": int(followed[-1]),
            "switches": int(changes.size), "first_switch_s": first_switch, "person_let_go_s": let_go}


def _write_records(config: BenchmarkConfig, records: list[dict[str, Any]]):
    path = config.out / "rollouts.csv"
    atomic_write_csv(path, records, ROLLOUT_COLUMNS)
    return path


def _plot_beliefs(config: BenchmarkConfig, examples, human_examples, dt: float, move_s: float | None = None,
                  person_s: tuple[float, float] | None = None):
    """Fig. 4.24-4.27: the proposed approach's belief (eq. 4.16) in Table 4.1 (mailbox moved at
    ``move_s``) and in the two Table 4.2 cases of the thesis (the person's window ``person_s``), and
    the cloner's most likely mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = ["tab:cyan", "tab:orange", "tab:red"]
    panels = [(f"Fig. 4.25: proposed, Table 4.1, intended mode {m}", r, "move")
              for m, r in enumerate(examples.get("Proposed Approach", []))]
    cases = {(1, 0): "Fig. 4.26 (should hold): robot 1, person pulls to 0",
             (1, 2): "Fig. 4.27 (should yield): robot 1, person pulls to 2"}
    panels += [(title, human_examples[key], "person") for key, title in cases.items() if key in human_examples]
    panels += [(f"Fig. 4.24: cloner, Table 4.1, intended mode {m}", r, "move")
               for m, r in enumerate(examples.get("Baseline", []))]
    n = max(len(panels), 1)
    cols = 3
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(11, 2.9 * ((n + cols - 1) // cols)), squeeze=False)
    for ax, (title, r, event) in zip(axes.flat, panels):
        if event == "move" and move_s is not None:
            ax.axvline(move_s, color="0.3", ls=":", lw=1, label="mailbox moved")
        if event == "person" and person_s is not None:
            ax.axvspan(*person_s, color="0.85", label="person may pull")
        if "belief" in r:
            b = r["belief"]
            t = np.arange(len(b)) * dt
            for m in range(3):
                ax.plot(t, b[:, m], color=colors[m], label=f"mode {m}")
            ax.set_ylabel("belief z")
        else:
            f = np.array(r["followed"])
            t = np.arange(len(f)) * dt
            for m in range(3):
                ax.plot(t, (f == m).astype(float), color=colors[m], label=f"mode {m}")
            ax.set_ylabel("followed (most likely)")
        ax.set_title(f"{title}\n-> executed mode {r['executed']}", fontsize=8)
        ax.set_xlabel("time (s)")
        ax.set_ylim(-0.05, 1.05)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    person_axes = [ax for ax, p in zip(axes.flat, panels) if p[2] == "person"]
    if person_axes:
        person_axes[0].legend(fontsize=6)
    fig.suptitle("Fig. 4.24-4.27: mode belief of the proposed approach (eq. 4.16) vs the cloner's most likely mode "
                 "(the person lets go earlier once the arm resists)", fontsize=9)
    fig.tight_layout()
    config.out.mkdir(parents=True, exist_ok=True)
    path = config.out / "fig_4_25_belief.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_cost(config: BenchmarkConfig, policy, examples, coarse: bool = False):
    """Fig. 4.28: ``-log sum_{mode, time, height} exp(-J)`` over an XY grid for one test layout."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from iocgym.datasets.mail_delivery import OBJECTS, TABLE_Z, layout_from_options
    from iocgym.envs.baxter_mail_delivery import WORKSPACE_HIGH, WORKSPACE_LOW

    ex = examples.get("Proposed Approach") or next(iter(examples.values()))
    lay = layout_from_options(ex[0]["layout"])
    F = lay.frames()
    xs = np.linspace(WORKSPACE_LOW[0], WORKSPACE_HIGH[0] - 0.1, 18 if coarse else 36)
    ys = np.linspace(-0.38, 0.7, 24 if coarse else 48)
    heights = TABLE_Z + np.array([0.03, 0.12])
    times = np.linspace(0, float(np.mean(policy.durations_)), 8 if coarse else 16)
    neg = np.full((len(ys), len(xs)), -np.inf)
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            vals = [-policy.mode_costs(np.array([x, y, z]), F, t) for z in heights for t in times]
            v = np.concatenate(vals)
            mx = v.max()
            neg[iy, ix] = mx + np.log(np.exp(v - mx).sum())
    fig, ax = plt.subplots(figsize=(5, 6))
    cs = ax.contourf(xs, ys, np.clip(neg, np.percentile(neg, 40), None), levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="log sum exp(-J) over mode, time, height")
    cols = ["white", "cyan", "orange", "tab:blue", "tab:orange", "tab:brown"]
    for i, n in enumerate(OBJECTS):
        ax.plot(*lay.positions[i, :2], "o", color=cols[i], mec="k")
        ax.annotate(n, lay.positions[i, :2], fontsize=7, color="w")
    ax.set_xlabel("x (m, base)")
    ax.set_ylabel("y (m)")
    ax.set_title("Fig. 4.28: learned cost over the workspace", fontsize=9)
    fig.tight_layout()
    path = config.out / "fig_4_28_cost.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _write_gifs(config: BenchmarkConfig, examples) -> list:
    files = []
    try:
        import imageio.v2 as imageio
    except ImportError:  # pragma: no cover - imageio is a dependency
        return files
    for m, r in enumerate(examples):
        if r["frames"]:
            path = config.out / f"rollout_mode{m}.gif"
            imageio.mimsave(path, [np.asarray(f) for f in r["frames"]], duration=0.1)
            files.append(path)
    return files
