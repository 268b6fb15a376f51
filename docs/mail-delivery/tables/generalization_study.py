"""Study: how far the learned prediction of each mode lies from the demonstrator's own plan on new
layouts, and which fit settings bring it closer (validation by new layouts, no rollouts).

``held-out-seeds/yield_evidence.py`` found that the missed yields of Table 4.2 are where the
model's prediction of the person's mode is several centimetres from the person's own plan. This
measures that error directly: the policy is fitted on the benchmark's 12 demonstrations of a seed
(the true mode labels, so the clustering is out of the comparison), and on ``N_LAYOUTS`` new layouts
(drawn by the env's sampler from a seed stream the benchmark does not use) the predicted position
of mode m (:meth:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy.reference_position`, in the
frames the robot sees at reset) is compared with the Table 4.2 person's plan of mode m
(:func:`~iocgym.benchmarks.mail_delivery_tables.person_plan`) at every control step, over the first second of the Table 4.2
person's pull and from the lowest point at the via area to suction off (at the mean event times).
Reported: the mean distance (cm) per mode.

    python docs/mail-delivery/tables/generalization_study.py SEED [SEED ...]   # e.g. 1 2 (tuning seeds)

Settings compared (``SETTINGS``): the policy's covariance shrinkage, pooling window and ridge, and,
for scale, more demonstrations per mode (beyond the thesis's 4).
"""
import sys

import gymnasium as gym
import numpy as np

import iocgym  # noqa: F401  (registers the environments)
from iocgym.agents.adaptive_mode_policy import AdaptiveModePolicy
from iocgym.benchmarks.mail_delivery_tables import PERSONS, demonstration_events, person_plan, training_demonstrations
from iocgym.envs.baxter_mail_delivery import OBS_INDEX, frames_from_observation

N_LAYOUTS = 40
WINDOWS = ("the first 1 s of the Table 4.2 pull", "via dip to suction off")
SETTINGS = {
    "default (shrinkage 0.1, window 2, ridge 4e-6)": {},
    "shrinkage 0": {"shrinkage": 0.0},
    "shrinkage 0.3": {"shrinkage": 0.3},
    "shrinkage 0.5": {"shrinkage": 0.5},
    "shrinkage 0.8": {"shrinkage": 0.8},
    "shrinkage 1 (isotropic)": {"shrinkage": 1.0},
    "window 0": {"time_window": 0},
    "window 1": {"time_window": 1},
    "window 5": {"time_window": 5},
    "window 10": {"time_window": 10},
    "ridge 1e-6": {"reg_covar": 1e-6},
    "ridge 1e-4": {"reg_covar": 1e-4},
    "ridge 4e-4": {"reg_covar": 4e-4},
    "window 0 and shrinkage 0.2": {"time_window": 0, "shrinkage": 0.2},
    "window 0 and shrinkage 0.3": {"time_window": 0, "shrinkage": 0.3},
    "window 0 and shrinkage 0.5": {"time_window": 0, "shrinkage": 0.5},
    "window 1 and shrinkage 0.3": {"time_window": 1, "shrinkage": 0.3},
    "8 demonstrations per mode (defaults)": {"n_per_mode": 8},
    "16 demonstrations per mode (defaults)": {"n_per_mode": 16},
}


def fit(seed: int, n_per_mode: int = 4, **params) -> tuple[AdaptiveModePolicy, np.ndarray]:
    """The benchmark's fit of ``seed`` on the true labels, with ``params`` overriding the policy's
    defaults; also the mean event phases."""
    demos = training_demonstrations(seed, n_per_mode=n_per_mode)
    events = demonstration_events(demos.states, demos.frames, demos.extras["events"])
    policy = AdaptiveModePolicy(random_state=seed, evidence_outlier=4.0, **params).fit(
        demos.states, demos.frames, demos.extras["duration"], demos.extras["events"][:, [0, 2]], demos.phase,
        labels=demos.labels["mode"], events=events)
    return policy, events.mean(axis=0)


def plan_error(policy: AdaptiveModePolicy, ev_mean: np.ndarray, layouts: list[tuple[np.ndarray, object]],
               dt: float) -> np.ndarray:
    """``(2, 3)`` mean distance (m) of each mode's prediction from the person's plan over the two
    windows of :data:`WINDOWS`."""
    D = float(np.mean(policy.durations_))
    times = ev_mean * D
    pull = times[2] + PERSONS["gives-up"]["human_delay"]
    windows = [np.arange(int(np.ceil(pull / dt)), int((pull + 1.0) / dt)),
               np.arange(int(np.ceil(times[2] / dt)), int(times[3] / dt))]
    err = np.zeros((2, 3))
    for frames, layout in layouts:
        for m in range(3):
            plan = person_plan(layout, m, times, D, dt)
            ref = np.array([policy.reference_position(frames, k * dt)[m] for k in windows[1]])
            d = np.linalg.norm(ref - plan[windows[1]], axis=1)
            err[0, m] += d[np.isin(windows[1], windows[0])].mean()
            err[1, m] += d.mean()
    return err / len(layouts)


def main(seeds: list[int]) -> None:
    from iocgym.datasets.mail_delivery import layout_from_options

    env = gym.make("iocgym/BaxterMailDelivery-v0")
    dt = env.unwrapped.dt
    print(f"Prediction of each mode against the person's plan on {N_LAYOUTS} new layouts per seed (mean distance, "
          f"cm; `generalization_study.py`, seeds {', '.join(map(str, seeds))}; true labels). Windows: {WINDOWS[0]} "
          f"(from 0.15 s after the mean via dip) / {WINDOWS[1]}.\n")
    print("| setting | " + " | ".join(f"seed {s}: mode 0 / 1 / 2, pull" for s in seeds)
          + " | mean, pull | mean, dip to suction off |")
    print("|---|" + "---|" * (len(seeds) + 2))
    layouts = {}
    for s in seeds:
        rng = np.random.default_rng(np.random.SeedSequence([s, 4199]))
        layouts[s] = []
        for ls in rng.integers(2**31, size=N_LAYOUTS):
            obs, info = env.reset(seed=int(ls), options={"mode": 0})
            assert obs[OBS_INDEX["holding"]][0] < 0.5
            layouts[s].append((frames_from_observation(obs), layout_from_options(info["layout"])))
    for name, params in SETTINGS.items():
        cells, means = [], []
        for s in seeds:
            e = 100 * plan_error(*fit(s, **params), layouts[s], dt)
            cells.append(" / ".join(f"{v:.1f}" for v in e[0]))
            means.append(e.mean(axis=1))
        pull, whole = np.mean(means, axis=0)
        print(f"| {name} | " + " | ".join(cells) + f" | {pull:.2f} | {whole:.2f} |", flush=True)
    env.close()


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: generalization_study.py SEED [SEED ...]")
    main([int(a) for a in sys.argv[1:]])
