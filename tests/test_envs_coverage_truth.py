"""Constructor argument checks of the envs (coverage audit): a None, a string or a bool where a
number belongs is a ValueError naming the argument (numpy's ``isfinite`` had raised a TypeError
for None and strings, which the project's rule on bad input forbids), and the named options list
what they allow. Every case raises before a MuJoCo model is built."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from iocgym.envs._checks import is_finite_number

ENV_CLASSES = {
    "kuka": "iocgym.envs.kuka_letter_writing:KukaLetterWritingEnv",
    "kuka_goal": "iocgym.envs.goal_wrappers:KukaLetterWritingGoalEnv",
    "allegro": "iocgym.envs.allegro_pen_writing:AllegroPenWritingEnv",
    "kuka_allegro": "iocgym.envs.kuka_allegro_writing:KukaAllegroWritingEnv",
    "baxter": "iocgym.envs.baxter_mail_delivery:BaxterMailDeliveryEnv",
    "image_to_motion": "iocgym.envs.image_to_motion_writing:ImageToMotionWritingEnv",
}


def _cls(key):
    module, name = ENV_CLASSES[key].split(":")
    return getattr(importlib.import_module(module), name)


# (env, argument): each had raised a TypeError for None and / or "abc"
CASES = [
    ("kuka", "frame_skip"), ("kuka", "contact_distance"), ("kuka", "posture_stiffness"),
    ("kuka", "dynamics_refresh"), ("kuka", "stiffness_range"), ("kuka", "normal_force_range"),
    ("kuka_goal", "distance_threshold"),
    ("allegro", "frame_skip"),
    ("kuka_allegro", "grasp_stiffness"), ("kuka_allegro", "grasp_rot_stiffness"),
    ("baxter", "frame_skip"), ("baxter", "timestep"), ("baxter", "max_step"), ("baxter", "orientation_stiffness"),
    ("baxter", "motor_noise"), ("baxter", "tag_noise"), ("baxter", "tag_dropout"), ("baxter", "success_bonus"),
    ("image_to_motion", "kp"), ("image_to_motion", "ink_threshold"), ("image_to_motion", "off_surface_weight"),
]


@pytest.mark.parametrize("env, arg", CASES)
@pytest.mark.parametrize("bad", [None, "abc", True])
def test_a_non_number_argument_is_a_value_error_naming_it(env, arg, bad):
    name = "refresh_every" if arg == "dynamics_refresh" else arg  # the controller's name for it
    with pytest.raises(ValueError, match=rf"{name}\b.*must|{name} must"):
        _cls(env)(**{arg: bad})


@pytest.mark.parametrize("arg, value", [
    ("stiffness_range", (30.0,)), ("stiffness_range", "ab"), ("stiffness_range", (30.0, "x")),
    ("stiffness_range", {"lo": 1, "hi": 2}), ("normal_force_range", (0.0, np.nan)),
])
def test_kuka_ranges_must_be_two_numbers(arg, value):
    with pytest.raises(ValueError, match=f"{arg} must"):
        _cls("kuka")(**{arg: value})


@pytest.mark.parametrize("arg, value, allowed", [
    ("robot", "ur5", "['iiwa14', 'lwr4']"),
    ("board", "round", "('flat', 'upright')"),
    ("controller", "ros", "('mujoco', 'python')"),
    ("source", "mnist", "('lasa', 'uji')"),
])
def test_kuka_unknown_names_list_the_allowed_ones(arg, value, allowed):
    with pytest.raises(ValueError, match=rf"unknown {arg} '{value}'; allowed: " + allowed.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[").replace("]", r"\]")):
        _cls("kuka")(**{arg: value})


def test_is_finite_number_truth_table():
    yes = [0, 1, -2.5, np.float32(3.0), np.int64(4), np.array(5.0), 1e308]
    no = [None, "1", b"1", True, np.bool_(False), np.nan, np.inf, -np.inf, [1.0], np.array([1.0]), (1, 2), {}, 1j,
          object()]
    assert all(is_finite_number(v) for v in yes)
    assert not any(is_finite_number(v) for v in no)
