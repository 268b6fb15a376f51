"""Shared test setup: the datasets folder and headless rendering."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

_SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"
if "IOCGYM_DATA" not in os.environ and _SHARED.is_dir():
    os.environ["IOCGYM_DATA"] = str(_SHARED)


@pytest.fixture(scope="session")
def uji_v1_dir() -> Path:
    """The folder holding the 11 UJI v1 files (skips the test when the data is absent)."""
    folder = Path(os.environ.get("IOCGYM_DATA", str(_SHARED))) / "uji" / "v1"
    if not (folder / "UJIpenchars-w01").is_file():
        pytest.skip(f"UJI v1 not found in {folder}; set IOCGYM_DATA")
    return folder


@pytest.fixture(scope="session")
def tiny_assoc_vae(tmp_path_factory, uji_v1_dir) -> Path:
    """A small AssocVAE checkpoint fitted on real 5.6.1 pairs (the UJI v1 originals of a, c, e, o, l)."""
    from threadpoolctl import threadpool_limits

    from iocgym.agents.assoc_vae import AssocVAE
    from iocgym.datasets import image_motion as im
    from iocgym.datasets import load_uji

    letters = im.single_stroke_characters(load_uji(1, root=uji_v1_dir), "aceol")
    with threadpool_limits(1):
        pairs = im.generate_pairs([c.strokes[0] for c in letters], labels=[c.label for c in letters])
        vae = AssocVAE(latent_dim=4, image_hidden=(64, 32), motion_hidden=(32, 16), lr=3e-3, max_epochs=60, patience=60,
                       motion_std=0.3, n_threads=1, random_state=0).fit(pairs.images, pairs.motions)
    return vae.save(tmp_path_factory.mktemp("assoc-vae") / "assoc_vae.pt")


@pytest.fixture()
def frames_from_two_threads():
    """``f(backend, request)``: the last animation frame of the same Draw request served on two
    different threads (a GL context is bound to one thread; the studio answers on many)."""
    import threading

    import numpy as np

    def run(backend, request) -> list:
        frames: list = []
        for _ in range(2):
            t = threading.Thread(target=lambda: frames.append(np.asarray(backend.run(request).frames[-1])))
            t.start()
            t.join()
        return frames

    return run


@pytest.fixture()
def saved_figures(monkeypatch) -> dict:
    """What every matplotlib figure saved during the test showed, by file name: ``"axis_labels"``
    (``(xlabel, ylabel)`` of each visible axes) and ``"legends"`` (the legend texts, in order)."""
    from matplotlib.figure import Figure

    seen: dict = {}
    savefig = Figure.savefig

    def recording_savefig(fig, fname, *args, **kwargs):
        seen[Path(fname).name] = {
            "axis_labels": [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes if ax.axison],
            "legends": [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()],
        }
        return savefig(fig, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", recording_savefig)
    return seen


@pytest.fixture()
def temp_agent():
    """``temp_agent(name, factory, *protocols)`` registers an agent for this test only; a spec it
    replaced (an overwritten built-in) comes back after the test."""
    from iocgym.agents import registry

    replaced: dict = {}

    def add(name, factory, *protocols):
        replaced.setdefault(name, registry._REGISTRY.get(name))
        registry.register(name, factory, protocols=protocols, overwrite=True, source="tests")

    yield add
    for name, spec in replaced.items():
        if spec is None:
            registry._REGISTRY.pop(name, None)
        else:
            registry._REGISTRY[name] = spec
