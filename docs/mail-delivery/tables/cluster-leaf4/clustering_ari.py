"""How well the policy's random-trees clustering (Algorithm 3) finds the three modes of the
``mail-delivery-tables`` training demonstrations of seeds 0-7, by its ``N_D^min``.

The demonstrations, the clustering (the policy's own ``_cluster``: 1,000 trees over ``cluster_horizon``
= 20 phase steps, eq. 2.23) and its seed are the ones
:class:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy` uses in the benchmark's fit; the score is the adjusted Rand index against the true modes.

    python docs/mail-delivery/tables/cluster-leaf4/clustering_ari.py 4 3,4,5,6 > ari_4.md   # 40 s
    python docs/mail-delivery/tables/cluster-leaf4/clustering_ari.py 8 3,4 > ari_8.md       # 3 min
"""
import sys

import numpy as np
from sklearn.metrics import adjusted_rand_score

from iocgym.agents.adaptive_mode_policy import AdaptiveModePolicy
from iocgym.benchmarks.mail_delivery_tables import training_demonstrations


def main(n_per_mode: int, leaves: tuple[int, ...], seeds: range = range(8)) -> None:
    print(f"Random-trees clustering (1,000 trees) of the training demonstrations, {n_per_mode} per mode: adjusted "
          "Rand index against the true modes by N_D^min (`clustering_ari.py`).\n")
    print("| seed | " + " | ".join(f"N_D^min = {v}" for v in leaves) + " |")
    print("|---|" + "---|" * len(leaves))
    for seed in seeds:
        demos = training_demonstrations(seed, n_per_mode=n_per_mode)
        cluster_seed = int(np.random.default_rng(seed).integers(2**31))  # as AdaptiveModePolicy.fit draws it
        aris = []
        for leaf in leaves:
            labels = AdaptiveModePolicy(cluster_min_samples_leaf=leaf)._cluster(
                demos.states, demos.frames, demos.phase, cluster_seed)
            aris.append(adjusted_rand_score(demos.labels["mode"], labels))
        print(f"| {seed} | " + " | ".join(f"{a:.2f}" for a in aris) + " |", flush=True)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: clustering_ari.py N_PER_MODE LEAF[,LEAF...]")
    main(int(sys.argv[1]), tuple(int(v) for v in sys.argv[2].split(",")))
