"""The setup shared by the posterior-search studies of this folder (imported by them).

The model (the first command-line argument, by default the ``assoc_vae.pt`` that
``iocgym bench image-to-motion`` saves), the benchmark's training split (200 per character, seed 0)
and its straight-line initializer (the joint-space line between the training motions' mean start
and end poses), as the benchmark builds them.
"""
import sys
from pathlib import Path
from types import SimpleNamespace

from iocgym.agents.assoc_vae import AssocVAE  # torch before any GL context
from iocgym.agents.posterior_optimization import straight_line_motion
from iocgym.datasets import image_motion as im


def posterior_setup() -> SimpleNamespace:
    """model (its path), vae, train (the benchmark's training split), line (the straight-line motion)."""
    model = Path(sys.argv[1] if len(sys.argv) > 1 else "results/image-to-motion/assoc_vae.pt")
    train, _ = im.load_image_motion(n_per_char=200, seed=0).split(test_fraction=0.2, seed=0)
    joints = im.motions_to_joints(train.motions)
    line = straight_line_motion(joints[:, 0].mean(axis=0), joints[:, -1].mean(axis=0))
    return SimpleNamespace(model=model, vae=AssocVAE.load(model), train=train, line=line)
