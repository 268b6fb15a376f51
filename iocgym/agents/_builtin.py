"""Registration of iocgym's own agents (by import path: nothing heavy is imported here).

Add one ``register(...)`` call per agent.
"""

from iocgym.agents.registry import register

# Stable-Baselines3 baselines (issue 14): RL on the env rewards, BC on SB3 policies.
for _algo in ("ppo", "sac", "td3"):
    register(f"sb3-{_algo}", "iocgym.agents.baselines.sb3:SB3Agent", protocols=("Policy",),
             description=f"Stable-Baselines3 {_algo.upper()} on the env reward (per-env hyperparams, sb3_hyperparams.toml)",
             defaults={"algo": _algo}, quick_defaults={"quick": True})
register("sb3-bc", "iocgym.agents.baselines.bc:BehaviorCloning", protocols=("Policy",),
         description="behaviour cloning of an SB3 ActorCriticPolicy from demonstrated actions (Gaussian NLL)",
         quick_defaults={"n_epochs": 5})
del _algo

# Ensemble IOC, MEIOC and the SVR behaviour-cloning baseline (issue 3, thesis 4.3-4.4, Fig. 4.10-4.12).
register("ensemble-ioc", "iocgym.agents.ensemble_ioc:EnsembleIOC", protocols=("CostToGoLearner", "TrajectoryPredictor"),
         description="Ensemble IOC (Alg. 3-4): bagged random-subspace partitions, quadratic cost-to-go per subset under known passive dynamics (eq. 4.4, 4.9)")
register("meioc", "iocgym.agents.ensemble_ioc:MEIOC", protocols=("CostToGoLearner",),
         description="MEIOC: Ensemble IOC without passive dynamics (MaxEnt / bagged GMM special case, Fig. 4.10)")
register("svr", "iocgym.agents.baselines.svr:SVRCloner", protocols=("TrajectoryPredictor",),
         description="SVR behaviour cloning x_t -> x_t+1 by regressing the increment (RBF kernel, CV hyperparameters; Fig. 4.12 baseline)",
         quick_defaults={"max_cv_samples": 400, "max_fit_samples": 1500, "C_grid": (1.0, 10.0), "gamma_grid": (0.3, 1.0)})
register("svr-next", "iocgym.agents.baselines.svr:SVRCloner", protocols=("TrajectoryPredictor",),
         description="SVR behaviour cloning regressing x_t+1 itself (the thesis's wording of the Fig. 4.12 baseline)",
         defaults={"target": "next"},
         quick_defaults={"max_cv_samples": 400, "max_fit_samples": 1500, "C_grid": (1.0, 10.0), "gamma_grid": (0.3, 1.0)})

# Variable-impedance execution of learned costs (issue 6, thesis 3.3, 3.6.3, Fig. 3.15-3.16).
register("impedance-learned", "iocgym.agents.impedance_policy:ImpedancePolicy", protocols=("Policy",),
         description="ImpedancePolicy: reference x^r_t + stiffness K_t from a learned cost (eq. 3.1, 3.5) via an impedance action encoder",
         defaults={"name": "learned"})
register("constant-low", "iocgym.agents.impedance_policy:ConstantImpedancePolicy", protocols=("Policy",),
         description="constant low stiffness (150 N/m) along the reference (3.6.3 baseline)", defaults={"stiffness": 150.0, "name": "constant-low"})
register("constant-high", "iocgym.agents.impedance_policy:ConstantImpedancePolicy", protocols=("Policy",),
         description="constant high stiffness (2000 N/m) along the reference (3.6.3 baseline)", defaults={"stiffness": 2000.0, "name": "constant-high"})

# Chapter 4.5 / 4.7.2 (issue 8): sigma-lognormal handwriting synthesis.
register("lognormal-handwriting", "iocgym.agents.lognormal_handwriting:LognormalHandwritingModel", protocols=("TrajectoryLearner",),
         description="trajectory-level random-partition cost ensemble in sigma-lognormal space (4.4-4.5, eq. 4.15); synthesize(label, n)",
         quick_defaults={"n_estimators": 3})

# IOC baselines of Fig. 4.9-4.13 (issue 4). Defaults are the pendulum's (section 4.7.1): angle
# period 2 pi (dimension 0), Laplace windows of 10 steps (0.5 s; the upright equilibrium is
# unstable, so the dynamics Jacobians of long windows blow up). Quick: fewer segments/restarts.
_PENDULUM_PERIODS = (6.283185307179586, None)
register("maxent-rbf", "iocgym.agents.baselines.maxent_ioc:MaxEntIOC", protocols=("CostLearner",),
         description="MaxEnt IOC, Laplace approximation (Levine & Koltun 2012), 25 RBF state features (Fig. 4.9a)",
         defaults={"features": "rbf", "periods": _PENDULUM_PERIODS, "segment_length": 10, "random_state": 0},
         quick_defaults={"max_segments": 100, "max_iter": 100})
register("maxent-quad", "iocgym.agents.baselines.maxent_ioc:MaxEntIOC", protocols=("CostLearner",),
         description="MaxEnt IOC, Laplace approximation (Levine & Koltun 2012), quadratic features containing the true cost (Fig. 4.9b)",
         defaults={"features": "quadratic", "periods": _PENDULUM_PERIODS, "segment_length": 10, "random_state": 0},
         quick_defaults={"max_segments": 100, "max_iter": 100})
register("gpirl", "iocgym.agents.baselines.gpirl:GPIRL", protocols=("CostLearner",),
         description="GPIRL (Levine et al. 2011) with the CIOC Laplace likelihood: ARD GP cost, 64 inducing states, L-BFGS restarts (Fig. 4.9c)",
         defaults={"periods": _PENDULUM_PERIODS, "segment_length": 10, "max_segments": 300, "n_restarts": 2, "random_state": 0},
         quick_defaults={"max_segments": 60, "n_inducing": 24, "n_restarts": 0, "max_iter": 60})
register("optv", "iocgym.agents.baselines.optv:OptV", protocols=("CostToGoLearner",),
         description="OptV (Dvijotham & Todorov 2010): LMDP cost-to-go, 25 RBFs, known passive dynamics (Fig. 4.9d)",
         defaults={"periods": _PENDULUM_PERIODS, "quadrature": 10},
         quick_defaults={"quadrature": 6})

# Chapter 3 structured cost-to-go learning (issue 5, Alg. 1, eq. 3.12/3.17) and its unstructured alternative (3.3).
register("structured-cost-ioc", "iocgym.agents.structured_cost_ioc:StructuredCostIOC", protocols=("TrajectoryLearner",),
         description="structured cost-to-go IOC by CEM (Alg. 1): reference + Lambda_t in the Frenet frame (eq. 3.12), nullspace end points",
         quick_defaults={"n_iter": 60})
register("structured-cost-ioc-profile", "iocgym.agents.structured_cost_ioc:StructuredCostIOC", protocols=("TrajectoryLearner",),
         description="structured cost IOC, CEM over the reference only; Lambda_t eigenvalues by their exact conditional MLE (eigen_update='profile')",
         defaults={"eigen_update": "profile"}, quick_defaults={"n_iter": 60})
register("gaussian-trajectory", "iocgym.agents.structured_cost_ioc:GaussianTrajectoryModel", protocols=("TrajectoryLearner",),
         description="unstructured per-step Gaussian trajectory distribution, Lambda_t = Sigma_t^-1 (uniform prior, thesis 3.3)")
register("gaussian-trajectory-rbf", "iocgym.agents.structured_cost_ioc:GaussianTrajectoryModel", protocols=("TrajectoryLearner",),
         description="per-step Gaussian trajectory distribution with mean and covariance smoothed by 9 RBFs (eq. 3.9), no frame coupling",
         defaults={"smoothing_basis": 9})
register("tpgmm", "iocgym.agents.baselines.tpgmm:TPGMM", protocols=(),
         description="task-parameterized GMM with GMR on the phase (eq. 2.21-2.26); fit(positions, frames, phase)")
register("multimode-cloner", "iocgym.agents.baselines.tpgmm:MultiModeCloner", protocols=(),
         description="K-means (best of 500) groups + one TP-GMM per group, follows the most likely mode (4.7.3.2 baseline)")
register("random-trees-clustering", "iocgym.agents.trajectory_clustering:RandomTreesClustering", protocols=(),
         description="random-trees embedding of trajectories (Alg. 3 entropy splits, 1,000 trees) + spectral clustering (4.4)")

# Mode inference and adaptation (issue 10, thesis 4.6, 4.7.3.2, eq. 4.16, Tables 4.1-4.2).
register("mode-filter", "iocgym.agents.mode_filter:ModeFilter", protocols=(),
         description="latent Markov mode filter z' ~ (T^T z) * exp(-J_i(x')) in log space (eq. 4.16); T given or counted")
register("adaptive-mode-policy", "iocgym.agents.adaptive_mode_policy:AdaptiveModePolicy", protocols=(),
         description="per-mode ensembles of time-varying block-diagonal quadratic cost-to-go (eq. 4.19) + mode filter + LQR tracking (4.7.3.2)")

# Chapter 5 (issue 12, thesis 5.4-5.6, eq. 5.11-5.14, Fig. 5.6-5.12): image -> motion.
register("assoc-vae", "iocgym.agents.assoc_vae:AssocVAE", protocols=("ImageToMotion",),
         description="associative VAE: image and motion VAEs joined by a symmetric KL on the latent (eq. 5.11-5.13); CEM latent search for occluded input (eq. 5.14)",
         quick_defaults={"lr": 2e-3, "max_epochs": 30, "patience": 6})
for _cov in ("full", "diag"):
    for _pca in (False, True):
        register(f"gmm-{_cov}" + ("-pca" if _pca else ""), "iocgym.agents.baselines.gmm:GMMImageToMotion",
                 protocols=("ImageToMotion",),
                 description=f"GMM ({_cov} covariance{', per-modality PCA to 99% variance' if _pca else ''}) on [image, motion], "
                             "K by BIC, K-means init + restarts, motion by Gaussian mixture regression (5.6.2, Fig. 5.6)",
                 defaults={"covariance_type": _cov, "pca_variance": 0.99 if _pca else None,
                           "n_components_grid": (1, 3, 10) if _cov == "full" else (10, 50, 100, 200, 350),
                           "n_init": 1 if (_cov == "full" and not _pca) else 3, "max_iter": 20 if _cov == "full" else 100},
                 quick_defaults={"n_components_grid": (1, 2) if _cov == "full" else (2, 5), "n_init": 1, "max_iter": 20})
del _cov, _pca
