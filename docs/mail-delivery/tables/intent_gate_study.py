"""Study (negative): gate the robot's mode switches on the person's inferred intent.

Table 4.2's success rule reads "the robot identifies the human intention and follows the guidance
when the task constraint is fulfilled; follows its own motion when the guidance violates it"
(4.7.3.2 D). The policy's filter (eq. 4.16, the thesis's T) cannot represent a person who intends
an inadmissible mode: a pull towards mailbox 0 after the orange area puts the mass on mode 1, the
admissible mode least far from the hand. Tried here: a second filter over the same per-mode costs
with an ergodic T_h = (1 - eps) I + eps / 3 (per 100 steps, uniform start) stands for the person's
intent, and the robot leaves its mode for the filter's most probable mode only while the intent
filter's most probable mode is that same mode. ``INTENT_AHEAD=s`` makes the intent evidence the soft
minimum of each mode's cost over its schedule from now to ``s`` seconds ahead (a person arriving
early at their mailbox; ``INTENT_NAHEAD`` times). ``INTENT_RULE=admit`` blocks a switch only while the
intent filter's most probable mode is inadmissible (robot-filter belief below ``INTENT_ADMIT``, 0.01).

It patches :class:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy` for this process and runs
the CLI, e.g. (tuning seeds 1-2, 10 trials per cell, ~2.5 min each on 2 cores)::

    INTENT_EPS=0.2 python docs/mail-delivery/tables/intent_gate_study.py bench mail-delivery-tables \\
        --seed 1 --agents adaptive-mode-policy --set trials_50=0 --set gif=false --set baseline_42=false \\
        --set trials_42=10 --out /tmp/gate_s1

Measured 2026-12-23 (Table 4.2 totals; the unpatched policy in the same session in brackets):
tuning seeds 1 / 2, 10 trials per cell: eps 0.2: 86 [85] / 84 [83] of 90; eps 0.5: 85 / 83;
eps 0.2 with a 1.5 s look-ahead: 82 / 79 (the hold R2 H0 9 and 8 of 10, but the yields fall to 5-8
of 10); the admit rule with the look-ahead: 85 / 83, the unpatched numbers (the intent filter never
favours mode 0 when the robot's filter switches to mode 1). Held out, the agree rule, eps 0.2, 5 trials
per cell (``--set trials_42=5``): seeds 0 / 4 / 6: 36 [40] / 38 [41] / 37 [36] of 45, 111 against 117.
Not adopted: the intent filter sees the same costs, and while the hand is pulled towards mailbox 0
mode 0's cost sits at the outlier cap (its schedule expects the hand there only later), so the
intent filter favours mode 1 too; the gate mostly delays yields.
"""
import os
import sys

import numpy as np
from iocgym.agents import adaptive_mode_policy as amp
from iocgym.agents.mode_filter import ModeFilter

EPS = float(os.environ.get("INTENT_EPS", "0.2"))
AHEAD = float(os.environ.get("INTENT_AHEAD", "0"))
NAHEAD = int(os.environ.get("INTENT_NAHEAD", "6"))
RULE = os.environ.get("INTENT_RULE", "agree")
ADMIT = float(os.environ.get("INTENT_ADMIT", "0.01"))
_reset, _step = amp.AdaptiveModePolicy.reset, amp.AdaptiveModePolicy.step


def reset(self, mode):
    _reset(self, mode)
    m = int(self.n_modes)
    T = (1 - EPS) * np.eye(m) + EPS / m * np.ones((m, m))
    self.intent_ = ModeFilter(T, n_modes=m, evidence_scale=self.evidence_scale, transition_steps=100.0)
    self.intent_.reset(np.full(m, 1.0 / m))
    self.held_ = int(mode)


def step(self, ee_pos, frames, time, dt):
    n0 = len(self.cost_history_)
    target, grasp, g = _step(self, ee_pos, frames, time, dt)
    p, F = np.asarray(ee_pos, float), np.asarray(frames, float)
    if len(self.cost_history_) > n0:
        c = self.cost_history_[-1]
        if AHEAD > 0:
            cs = np.array([c] + [self.mode_costs(p, F, time + a) for a in np.linspace(AHEAD / NAHEAD, AHEAD, NAHEAD)])
            c = -np.log(np.mean(np.exp(-(cs - cs.min(axis=0))), axis=0)) + cs.min(axis=0)  # soft minimum over times
        self.intent_.update(c)
    if RULE == "agree":
        if g != self.held_ and self.intent_.mode_ == g:
            self.held_ = g
    elif g != self.held_ and self.filter_.belief_[self.intent_.mode_] >= ADMIT:
        self.held_ = g  # the person's intent is admissible: follow the robot's filter
    if g != self.held_:  # the switch is blocked: command the held mode
        self.mode_ = g = self.held_
        target = p + self.command(g, p, F, time + dt)
        on, off = self.grasp_window_[g]
        grasp = bool(on <= min((time + dt) / self.durations_[g], 1.0) < off)
    return target, grasp, g


amp.AdaptiveModePolicy.reset, amp.AdaptiveModePolicy.step = reset, step
if RULE not in ("agree", "admit"):
    raise SystemExit(f"INTENT_RULE must be 'agree' or 'admit', got {RULE!r}")
if __name__ == "__main__":
    from iocgym.cli import main

    sys.exit(main(sys.argv[1:]))
