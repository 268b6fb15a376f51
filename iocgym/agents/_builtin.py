"""Registration of iocgym's own agents (by import path: nothing heavy is imported here).

Add one ``register(...)`` call per agent.
"""

from iocgym.agents.registry import register

