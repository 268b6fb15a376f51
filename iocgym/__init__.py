"""iocgym: the reference implementation of H. Yin, *Incorporating Human Expertise in Robot
Motion Learning and Synthesis* (EPFL/IST 2018) as Gymnasium environments, agents and benchmarks.

Importing :mod:`iocgym` registers every environment under the ``iocgym/`` namespace
(gymnasium 1.x has no plugin hook). Registration is lazy: the MuJoCo modules are imported
only when an environment is made.
"""

from iocgym.envs import register_envs

__version__ = "0.1.0"

register_envs()

__all__ = ["__version__", "register_envs"]
