"""The chapter 5 Draw backend: drawn image -> AssocVAE -> Baxter joint motion -> MuJoCo (5.6.4, Fig. 5.8).

The thesis's image-to-motion pipeline in the studio. The 28x28 image of the drawing (the dataset
pipeline of 5.6.1, :func:`iocgym.studio.backends.prepare_request`) goes through a trained
:class:`~iocgym.agents.assoc_vae.AssocVAE`:

- **no erased pixels**: image encoder mean -> motion decoder (eq. 5.13), 147 RBF coefficients
  of a 7-joint Baxter trajectory;
- **erased pixels** (the page's eraser): they are *unobserved*, not blank. The latent is found
  by the cross-entropy method on eq. 5.14 (:meth:`~iocgym.agents.assoc_vae.AssocVAE.infer_occluded`,
  20 iterations x 20 samples, seeded by the request) and decoded to the motion; the page shows
  the recovered image and the drawing completed with it.

The motion is executed by ``iocgym/ImageToMotionWriting-v0``
(:meth:`~iocgym.envs.image_to_motion_writing.ImageToMotionWritingEnv.execute`: computed-torque
joint impedance, pen in frictional contact with the surface). The result's reference is the
motion's forward-kinematics pen path, its trace the simulated pen tip; both are in the surface
frame (m) and "pen down" means the tip within the env's ink threshold (1.5 mm) of the surface.
The model was trained on single-stroke letters and writes one continuous stroke: a drawing of
several strokes is read as one image and gets one stroke back.

"Looks like" lists the nearest UJI v1 characters in the model's latent space (Euclidean between
image-encoder means; for occluded input, from the latent CEM found).

The checkpoint is an :meth:`AssocVAE.save` file: ``iocgym bench image-to-motion`` writes the
model it selects to ``<out>/assoc_vae.pt``. The backend looks for it at the path given to
:class:`AssocVAEBackend` (``iocgym serve --assoc-vae PATH``), else at ``$IOCGYM_ASSOC_VAE``, else at
``<cache home>/studio/assoc_vae.pt``; without one it is listed as unavailable with that advice.
Importing this module registers the backend (default checkpoint lookup);
:func:`iocgym.studio.app.create_app` imports it, and a checkpoint given to it applies to that app
only (:func:`backend_spec`).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

import numpy as np

from iocgym.datasets import cache_home
from iocgym.studio.backends import (
    BackendSpec, DrawRequest, DrawResult, ImageNeighbours, SimulatedBackend, ink_panel, register_backend,
)

CHECKPOINT_ENV = "IOCGYM_ASSOC_VAE"


def default_checkpoint() -> Path:
    """``$IOCGYM_ASSOC_VAE`` when set, else ``<cache home>/studio/assoc_vae.pt``."""
    env = os.environ.get(CHECKPOINT_ENV)
    return Path(env).expanduser() if env else cache_home() / "studio" / "assoc_vae.pt"


def assoc_vae_available(checkpoint: str | os.PathLike | None = None) -> tuple[bool, str]:
    """Whether torch, the Baxter env and an AssocVAE checkpoint are there (and, if not, what to do)."""
    for module, extra in (("torch", "pip install torch (CPU build: torch==2.13.0)"),
                          ("mujoco", "pip install mujoco==3.11.0")):
        if importlib.util.find_spec(module) is None:
            return False, f"{module} is not installed ({extra})"
    path = Path(checkpoint).expanduser() if checkpoint is not None else default_checkpoint()
    if not path.is_file():
        return False, (f"no AssocVAE checkpoint at {path}: `iocgym bench image-to-motion` saves one to "
                       f"results/image-to-motion/assoc_vae.pt; start with `iocgym serve --assoc-vae PATH` "
                       f"or set {CHECKPOINT_ENV}")
    return True, ""


class AssocVAEBackend(SimulatedBackend):
    """Writes the AssocVAE's motion for the drawn image with the simulated Baxter (see the module docstring).

    The model is loaded at construction (a missing or unreadable checkpoint raises ValueError);
    the environment is built on the first request and reused; requests run one at a time on the
    backend's :class:`~iocgym.studio.backends.RenderThread` (the thread its GL context is bound to).
    ``n_iter`` x ``n_samples`` are the latent CEM's budget for erased pixels (5.6.5).
    """

    name = "assoc-vae"
    description = ("Baxter arm writes the motion the AssocVAE reads from the 28x28 image (ch. 5, eq. 5.13; "
                   "erased pixels: latent CEM of eq. 5.14), in MuJoCo (ImageToMotionWriting-v0)")

    def __init__(self, checkpoint: str | os.PathLike | None = None, frame_size: int = 240, n_frames: int = 40,
                 n_iter: int = 20, n_samples: int = 20) -> None:
        for label, v in (("frame_size", frame_size), ("n_frames", n_frames), ("n_iter", n_iter), ("n_samples", n_samples)):
            if int(v) != v or v < 1:
                raise ValueError(f"{label} must be a positive integer, got {v!r}")
        self.checkpoint = Path(checkpoint).expanduser() if checkpoint is not None else default_checkpoint()
        self.frame_size, self.n_frames = int(frame_size), int(n_frames)
        self.n_iter, self.n_samples = int(n_iter), int(n_samples)
        ok, reason = assoc_vae_available(self.checkpoint)
        if not ok:
            raise ValueError(reason)
        from iocgym.agents.assoc_vae import AssocVAE

        self.model_ = AssocVAE.load(self.checkpoint)
        super().__init__()
        self._neighbours = ImageNeighbours()
        self._latents: np.ndarray | None = None

    # ---------------------------------------------------------------- lazily built parts
    def _environment(self) -> Any:
        if self._env is None:
            from iocgym._gl import default_mujoco_gl
            default_mujoco_gl()
            from iocgym.envs.image_to_motion_writing import ImageToMotionWritingEnv

            self._env = ImageToMotionWritingEnv(render_mode="rgb_array", width=self.frame_size, height=self.frame_size)
        return self._env

    def neighbours(self, z: np.ndarray, k: int = 3) -> list[dict[str, Any]]:
        """The ``k`` nearest distinct UJI v1 labels to latent ``z`` (image-encoder means, Euclidean)."""
        self._neighbours.load()
        if self._latents is None:
            self._latents = self.model_.encode_images(self._neighbours.images_.reshape(-1, 28, 28))[0]
        d = np.linalg.norm(self._latents - np.asarray(z, dtype=np.float64)[None], axis=1)
        out, seen = [], set()
        for i in np.argsort(d, kind="stable"):
            label = str(self._neighbours.labels_[i])
            if label not in seen:
                seen.add(label)
                out.append({"label": label, "distance": round(float(d[i]), 3), "sample": str(self._neighbours.writers_[i])})
            if len(out) == k:
                break
        return out

    # ---------------------------------------------------------------- the request
    def _read(self, request: DrawRequest) -> tuple[np.ndarray, np.ndarray, list[tuple[str, np.ndarray]], str]:
        """``(motion, latent, extra images, how it was read)`` for the request's image and erased pixels."""
        model = self.model_
        image = np.asarray(request.image, dtype=np.float32)
        erased = np.asarray(request.occlusion, dtype=bool)
        if not erased.any():
            z = model.encode_images(image[None])[0][0]
            return (model.decode_motions(z[None])[0], z, [("the model's reconstruction of the input", model.decode_images(z[None])[0])],
                    "the image encoder's mean through the shared latent (eq. 5.13)")
        if erased.all():
            raise ValueError("every pixel of the image is erased: nothing is left to read")
        res = model.infer_occluded(image, ~erased, n_iter=self.n_iter, n_samples=self.n_samples, random_state=request.seed)
        how = (f"the latent found by CEM on eq. 5.14 ({self.n_iter} iterations x {self.n_samples} samples, from the "
               f"encoder's guess), the {int(erased.sum())} erased pixels taken as unobserved")
        return res.motion, res.z, [("recovered by the latent CEM", res.image),
                                   ("input completed: seen pixels kept, erased ones filled", res.completed)], how

    def _run(self, request: DrawRequest) -> DrawResult:
        from iocgym.datasets import image_motion as im

        motion, z, images, how = self._read(request)
        notes: list[str] = []
        env = self._environment()
        out = env.execute(motion)
        trace, height, joints = out["path"], out["height"], out["joints"]
        down = height < env.ink_threshold
        reference = im.motions_to_paths(motion[None])[0]
        reference_down = np.abs(im.surface_deviation(motion[None])[0]) < env.ink_threshold
        drawn = im.paths_to_images([env.drawn_strokes(trace, height)])[0]
        dt = im.DURATION / (len(trace) - 1)
        lo, hi = np.minimum(reference.min(0), trace.min(0)) - 0.005, np.maximum(reference.max(0), trace.max(0)) + 0.005
        frames = []
        for k in np.unique(np.linspace(0, len(trace) - 1, self.n_frames).round().astype(int)):
            ink = env.drawn_strokes(trace[: k + 1], height[: k + 1])
            arm = env.render_pose(joints[k], ink, preview=True)
            panel = ink_panel(trace, down, k + 1, lo, hi, self.frame_size, reference=reference, title="ink on the surface")
            frames.append(np.concatenate([arm, np.asarray(panel)], axis=1))
        err = np.linalg.norm(trace - reference, axis=1)
        if not down.any():
            notes.append("the pen never touched the surface: nothing was drawn")
        depth = -float(im.surface_deviation(motion[None])[0].min())
        if depth > 5e-4:
            notes.append(f"the motion presses the pen up to {1000 * depth:.1f} mm into the surface: the contact stops "
                         "it there, and friction drags the tip off the motion's own path (tracking RMSE)")
        return DrawResult(
            backend=self.name,
            kind=f"simulated Baxter left arm (MuJoCo) writing the AssocVAE's joint motion for the image (ch. 5): {how}",
            reference=reference, reference_pen_down=reference_down, trace=trace, trace_pen_down=down, dt=dt,
            frames=frames, fps=len(frames) / im.DURATION, units="m", notes=notes,
            metrics={"duration_s": im.DURATION,
                     "tracking_rmse": float(np.sqrt(np.mean(err[down] ** 2))) if down.any() else float("nan"),
                     "ink_fraction": float(down.mean()),
                     "pixel_error": float(np.sum((drawn.astype(np.float64) - np.asarray(request.image, np.float64)) ** 2))},
            images=images, neighbours=self.neighbours(z, 3),
            neighbours_note="nearest UJI v1 characters in the AssocVAE's latent space (Euclidean between image-encoder means)",
        )


def backend_spec(checkpoint: str | os.PathLike | None = None) -> BackendSpec:
    """The ``"assoc-vae"`` backend for ``checkpoint`` (default: :func:`default_checkpoint`, looked up
    when used), as a :class:`~iocgym.studio.backends.BackendSpec` for one studio app."""
    path = Path(checkpoint).expanduser() if checkpoint is not None else None
    return BackendSpec("assoc-vae", lambda: AssocVAEBackend(path), AssocVAEBackend.description,
                       lambda: assoc_vae_available(path))


register_backend("assoc-vae", backend_spec().factory, AssocVAEBackend.description, backend_spec().available)
