"""The Turing-like human-likeness study of thesis 4.7.2.2: design, stimuli, randomization.

The design follows 4.7.2.2 B: ``K`` characters (20 in the thesis), each shown on its own page
as ``n_options`` (5) animated handwriting motions of which exactly one is synthesized; Q1
"Which letter do you believe is written by a robot?" and Q2 a 1-5 Likert confidence; the order
of the pages and of the options on each page is randomized per participant; no skipping and no
going back (enforced by the server, :meth:`iocgym.studio.db.StudioDB.record_answer`); a
demographics page first.

Stimuli
-------
- **Human** samples: UJI Pen Characters v1 samples of writers held out from every model's
  training data (``human_writers``, default ``w09, w10, w11``). UJI has no time stamps; the
  points are taken as uniformly sampled in time at ``sample_rate_hz`` (pauses show as repeated
  points, as the tablet recorded them), and the pen is lifted for ``pen_up_s`` between strokes.
  The synthesized motions never stop (a lognormal speed profile is never zero), while 7-11 % of
  the points of the held-out writers' samples repeat: the stimuli keep that difference, which is
  the model's to close, not an artefact to remove from the human side, and a kinematic observer
  (``iocgym study analyze``'s machine observer) can use it.
- **Synthesized** samples, one per character and model (``models``):

  - ``"lognormal"``: the thesis's model,
    :class:`iocgym.agents.lognormal_handwriting.LognormalHandwritingModel` (``fit`` on the
    training writers' samples of the character, then ``synthesize(label, n, rng)``), with the
    human stimuli's time model; used when that module is installed;
  - ``"perturbation"``: a **fallback that is not the thesis model**: a training writer's sample
    of the character under a random affine map (rotation, shear, anisotropic scale) and a
    smooth random displacement field, keeping its timing. It exists so the study machinery can
    run before the lognormal model does; the study configuration records which was used.

  ``"auto"`` resolves to ``"lognormal"`` when available, else ``"perturbation"``.

Every stimulus is normalized the same way (centred, the larger side scaled to 1, y pointing
down for a canvas, coordinates rounded to 1e-3 and times to 1e-3 s), so neither size nor
numeric precision tells a human sample from a synthesized one. Participants receive only the
point sequences in their randomized order, never the answer key.
"""

from __future__ import annotations

import importlib
import importlib.util
import secrets
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from iocgym.datasets import Character, load_uji
from iocgym.datasets.letters import normalize_character

THESIS_CHARACTERS = ("a", "b", "c", "d", "e", "g", "h", "k", "m", "n", "p", "q", "r", "s", "u", "w", "y", "z", "2", "3")
"""Default 20 characters (the thesis does not list its 20; Fig. 4.17 shows letters and digits)."""

UJI_V1_WRITERS = tuple(f"w{i:02d}" for i in range(1, 12))
FALLBACK_MODEL = "perturbation"
THESIS_MODEL = "lognormal"
MODEL_NOTES = {
    THESIS_MODEL: "thesis 4.5 lognormal ensemble model (iocgym.agents.lognormal_handwriting)",
    FALLBACK_MODEL: "FALLBACK, NOT the thesis model: random affine + smooth warp of a training writer's sample",
}
TOKEN_ALPHABET = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_")


def lognormal_available() -> bool:
    """Whether the thesis's lognormal handwriting model (issue 8) is installed."""
    try:
        if importlib.util.find_spec("iocgym.agents.lognormal_handwriting") is None:
            return False
        module = importlib.import_module("iocgym.agents.lognormal_handwriting")
    except Exception:  # a module being installed or broken is "not available", not a crash
        return False
    return hasattr(module, "LognormalHandwritingModel")


_FLOAT_MAX = float(np.finfo(np.float64).max)


def _short(v: Any, n: int = 80) -> str:
    """``repr(v)`` cut to ``n`` characters (a 400-digit number in an error message)."""
    text = repr(v)
    return text if len(text) <= n else text[: n - 3] + "..."


@dataclass
class StudyConfig:
    """A researcher's configuration of the 4.7.2.2 study.

    Attributes:
        name: shown to the researcher only.
        characters: the UJI v1 labels, one page each (thesis: 20).
        n_options: motions per page, exactly one synthesized (thesis: 5).
        models: synthesis models; with several, each participant sees each character's
            synthesized option from one model, assigned in a balanced random way.
            ``"auto"``, ``"lognormal"`` or ``"perturbation"`` (see the module docstring).
        human_writers: UJI v1 writers whose samples are the human options (held out from the
            models' training data, which uses the other writers).
        seed: seeds the stimulus selection and synthesis (participants' orders are drawn
            from fresh OS entropy each, as a questionnaire would).
        sample_rate_hz: playback rate of the (untimed) UJI points.
        pen_up_s: pause between strokes (s, 0-10).
        open_enrollment: anyone who opens the study page gets a fresh participant token;
            otherwise only tokens the researcher issued are accepted.
        warp: amplitude of the fallback generator's perturbation (fraction of the size, 0-1).
    """

    name: str = "human-likeness"
    characters: list[str] = field(default_factory=lambda: list(THESIS_CHARACTERS))
    n_options: int = 5
    models: list[str] = field(default_factory=lambda: ["auto"])
    human_writers: list[str] = field(default_factory=lambda: ["w09", "w10", "w11"])
    seed: int = 0
    sample_rate_hz: float = 50.0
    pen_up_s: float = 0.15
    open_enrollment: bool = True
    warp: float = 0.06

    def validate(self, available_labels: Sequence[str] | None = None) -> "StudyConfig":
        """Check every field; raise ValueError naming the bad one and what is allowed."""
        if not isinstance(self.name, str) or not self.name.strip() or len(self.name) > 200:
            raise ValueError("name must be a non-empty string of at most 200 characters")
        if not isinstance(self.characters, (list, tuple)) or not 1 <= len(self.characters) <= 62:
            raise ValueError(f"characters must be a list of 1..62 UJI labels, got {self.characters!r}")
        if not all(isinstance(c, str) for c in self.characters):
            raise ValueError(f"characters must be a list of UJI label strings, got {self.characters!r}")
        chars = list(self.characters)
        if len(set(chars)) != len(chars):
            raise ValueError(f"characters must be distinct, got {chars}")
        if available_labels is not None:
            bad = sorted(set(chars) - set(available_labels))
            if bad:
                raise ValueError(f"unknown characters {bad}; UJI v1 has {''.join(sorted(available_labels))}")
        if isinstance(self.n_options, bool) or not isinstance(self.n_options, int) or not 2 <= self.n_options <= 8:
            raise ValueError(f"n_options must be an integer in 2..8 (thesis: 5), got {self.n_options!r}")
        allowed = {"auto", THESIS_MODEL, FALLBACK_MODEL}
        if not isinstance(self.models, (list, tuple)) or not self.models or not all(isinstance(m, str) for m in self.models) \
                or not set(self.models) <= allowed or len(set(self.models)) != len(self.models):
            raise ValueError(f"models must be a non-empty list of distinct names from {sorted(allowed)}, got {self.models!r}")
        if THESIS_MODEL in self.models and not lognormal_available():
            raise ValueError("model 'lognormal' needs iocgym.agents.lognormal_handwriting, which is not installed; use 'auto' or 'perturbation'")
        writers = self.human_writers
        if not isinstance(writers, (list, tuple)) or not writers or not all(isinstance(w, str) for w in writers) \
                or not set(writers) <= set(UJI_V1_WRITERS) or len(set(writers)) != len(writers):
            raise ValueError(f"human_writers must be a list of distinct UJI v1 writers from {UJI_V1_WRITERS}, got {writers!r}")
        writers = list(writers)
        if len(writers) >= len(UJI_V1_WRITERS):
            raise ValueError("leave at least one UJI v1 writer out of human_writers to train the models on")
        if 2 * len(writers) < self.n_options - 1:
            raise ValueError(f"{len(writers)} held-out writers give {2 * len(writers)} samples per character, need n_options - 1 = {self.n_options - 1}")
        for key, (lo, hi) in (("sample_rate_hz", (1, 1000)), ("pen_up_s", (0, 10)), ("warp", (0, 1))):
            v = getattr(self, key)
            # a JSON number (not a boolean) that a float holds: a 400-digit integer is not one; bounded,
            # so that every stimulus lasts a finite time a participant can watch
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not -_FLOAT_MAX <= v <= _FLOAT_MAX \
                    or not lo <= v <= hi:
                raise ValueError(f"{key} must be a number in {lo}..{hi}, got {_short(v)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {_short(self.seed)}")
        if not isinstance(self.open_enrollment, bool):
            raise ValueError(f"open_enrollment must be true or false (a JSON boolean), got {_short(self.open_enrollment)}")
        return self

    def resolved_models(self) -> list[str]:
        """``models`` with ``"auto"`` replaced by the model available now."""
        auto = THESIS_MODEL if lognormal_available() else FALLBACK_MODEL
        out: list[str] = []
        for m in self.models:
            m = auto if m == "auto" else m
            if m not in out:
                out.append(m)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "StudyConfig":
        """Build from JSON; unknown keys raise ValueError listing the known ones."""
        if not isinstance(data, dict):
            raise ValueError("a study configuration must be a JSON object")
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown study configuration keys {unknown}; known: {sorted(known)}")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------------------------
# Stimuli
# --------------------------------------------------------------------------------------------


def _timed(strokes: Sequence[np.ndarray], times: Sequence[np.ndarray]) -> dict[str, Any]:
    """The client payload: strokes of ``[x, y, t]`` in a unit box, y down, rounded."""
    norm = normalize_character([np.asarray(s, dtype=np.float64) for s in strokes], size=1.0)
    out = []
    for s, t in zip(norm, times):
        xy = np.column_stack([s[:, 0] + 0.5, 0.5 - s[:, 1], np.asarray(t, dtype=np.float64)])
        out.append(np.round(xy, 3).tolist())
    duration = float(max(float(np.asarray(t)[-1]) for t in times))
    return {"strokes": out, "duration": round(duration, 3)}


def uniform_times(strokes: Sequence[np.ndarray], sample_rate_hz: float, pen_up_s: float) -> list[np.ndarray]:
    """Times of untimed pen samples: ``1 / sample_rate_hz`` apart, ``pen_up_s`` between strokes."""
    dt = 1.0 / sample_rate_hz
    times, start = [], 0.0
    for s in strokes:
        t = start + dt * np.arange(len(s))
        times.append(t)
        start = float(t[-1]) + pen_up_s + dt
    return times


def human_payload(char: Character, config: StudyConfig) -> dict[str, Any]:
    """A UJI sample as a stimulus (uniform sampling assumed, see the module docstring)."""
    return _timed(char.strokes, uniform_times(char.strokes, config.sample_rate_hz, config.pen_up_s))


def perturb_character(strokes: Sequence[np.ndarray], rng: np.random.Generator, warp: float = 0.06) -> list[np.ndarray]:
    """The fallback generator (NOT the thesis model): random affine map and smooth warp.

    Strokes are normalized to unit size, then mapped by ``R(theta) S(shear) diag(sx, sy)`` with
    ``theta ~ U(-0.15, 0.15)`` rad, shear ``~ U(-0.15, 0.15)``, ``sx, sy ~ U(0.9, 1.1)``, plus
    a displacement field ``warp * sum_k a_k sin(w_k . x + phi_k)`` with 3 random low-frequency
    waves per axis (``|w_k| <= 2 pi``). The sample order (timing) is kept.
    """
    norm = normalize_character(strokes, size=1.0)
    th, sh = rng.uniform(-0.15, 0.15, size=2)
    sx, sy = rng.uniform(0.9, 1.1, size=2)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    A = rot @ np.array([[1.0, sh], [0.0, 1.0]]) @ np.diag([sx, sy])
    W = rng.uniform(-2 * np.pi, 2 * np.pi, size=(2, 3, 2))  # axis, wave, direction
    phase = rng.uniform(0, 2 * np.pi, size=(2, 3))
    amp = rng.normal(0.0, 1.0, size=(2, 3)) / np.sqrt(3.0)
    out = []
    for s in norm:
        y = s @ A.T
        arg = np.einsum("nd,akd->nak", s, W) + phase[None]
        y = y + warp * np.einsum("ak,nak->na", amp, np.sin(arg))
        out.append(y)
    return out


def _lognormal_synthesize(label: str, train: list[Character], n: int, seed: int, config: StudyConfig) -> list[dict[str, Any]]:
    """Synthesized stimuli from the thesis's lognormal model (4.5, issue 8).

    A :class:`iocgym.agents.lognormal_handwriting.LognormalHandwritingModel` with its default
    hyperparameters is fitted on the training writers' samples of ``label`` with the same
    constant-rate time model as the human stimuli (``dt = 1 / sample_rate_hz``), so both play
    at the same speed; its ``synthesize(label, n, rng)`` samples are timed by the model, and
    the strokes are joined by the same ``pen_up_s`` pause as the human samples.
    """
    from iocgym.agents.lognormal_handwriting import LognormalHandwritingModel

    dt = 1.0 / config.sample_rate_hz
    model = LognormalHandwritingModel(dt=dt, random_state=seed).fit(train, labels=[label])
    out = []
    for c in model.synthesize(label, n, rng=seed):
        times, start = [], 0.0
        for t in c.times:
            t = np.asarray(t, dtype=np.float64)
            times.append(start + t - t[0])
            start = float(times[-1][-1]) + config.pen_up_s + dt
        out.append(_timed(c.strokes, times))
    return out


def build_stimuli(config: StudyConfig, characters: Sequence[Character] | None = None,
                  synthesizers: dict[str, Callable[..., list[dict[str, Any]]]] | None = None,
                  progress: Callable[[int, int, str], None] | None = None) -> list[dict[str, Any]]:
    """The stimuli of a study: per character, ``n_options - 1`` human slots then one per model.

    Rows have ``item, slot, character, source ('human'|'synthetic'), model, origin, payload``.
    ``characters`` defaults to all of UJI v1; ``synthesizers`` maps extra model names to
    callables ``(label, train_chars, n, seed, config) -> [payload]`` (for tests and plug-ins).
    ``progress(done, total, label)`` is called after each character (fitting the lognormal
    model takes seconds per character).
    """
    chars = list(load_uji(1) if characters is None else characters)
    config.validate(sorted({c.label for c in chars}))
    models = config.resolved_models()
    rng = np.random.default_rng(config.seed)
    held = set(config.human_writers)
    rows: list[dict[str, Any]] = []
    synth = {THESIS_MODEL: _lognormal_synthesize, **(synthesizers or {})}
    for item, label in enumerate(config.characters):
        humans = sorted((c for c in chars if c.label == label and c.writer in held), key=lambda c: (c.writer, c.session))
        train = [c for c in chars if c.label == label and c.writer not in held]
        if len(humans) < config.n_options - 1 or not train:
            raise ValueError(f"character {label!r}: {len(humans)} held-out samples and {len(train)} training samples; need {config.n_options - 1} and >= 1")
        pick = rng.choice(len(humans), size=config.n_options - 1, replace=False)
        for slot, k in enumerate(sorted(pick.tolist())):
            h = humans[k]
            rows.append({"item": item, "slot": slot, "character": label, "source": "human", "model": None,
                         "origin": f"uji-v1/{h.writer}/session{h.session}", "payload": human_payload(h, config)})
        for j, model in enumerate(models):
            slot = config.n_options - 1 + j
            if model == FALLBACK_MODEL:
                base = train[int(rng.integers(len(train)))]
                strokes = perturb_character(base.strokes, rng, config.warp)
                payload = _timed(strokes, uniform_times(strokes, config.sample_rate_hz, config.pen_up_s))
                origin = f"perturbation of uji-v1/{base.writer}/session{base.session}"
            else:
                payload = synth[model](label, train, 1, int(rng.integers(2**31)), config)[0]
                origin = f"{model} model trained on {len(train)} samples"
            rows.append({"item": item, "slot": slot, "character": label, "source": "synthetic", "model": model,
                         "origin": origin, "payload": payload})
        if progress is not None:
            progress(item + 1, len(config.characters), label)
    return rows


# --------------------------------------------------------------------------------------------
# Participants
# --------------------------------------------------------------------------------------------


def new_token() -> str:
    """A fresh participant or admin token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def valid_token(token: Any) -> bool:
    """Tokens are 16..64 URL-safe characters."""
    return isinstance(token, str) and 16 <= len(token) <= 64 and set(token) <= TOKEN_ALPHABET


def participant_plan(config: StudyConfig, stimuli: Sequence[dict[str, Any]], rng: np.random.Generator) -> list[dict[str, Any]]:
    """One participant's pages: a random page order, a model per page and a random option order.

    With several models, each is assigned to ``K / n_models`` characters (balanced, at random).
    A page is ``{item, character, model, slots, synthetic_slot}`` where ``slots[i]`` is the
    stimulus slot shown as option ``i``.
    """
    models = sorted({s["model"] for s in stimuli if s["source"] == "synthetic"})
    n_items = len(config.characters)
    order = rng.permutation(n_items)
    assign = np.resize(rng.permutation(len(models)), n_items)
    rng.shuffle(assign)
    synth_slot = {(s["item"], s["model"]): int(s["slot"]) for s in stimuli if s["source"] == "synthetic"}
    human_slots: dict[int, list[int]] = {}
    for s in stimuli:
        if s["source"] == "human":
            human_slots.setdefault(int(s["item"]), []).append(int(s["slot"]))
    plan = []
    for item in order.tolist():
        model = models[int(assign[item])]
        slots = np.array(sorted(human_slots[item]) + [synth_slot[(item, model)]])
        plan.append({"item": item, "character": config.characters[item], "model": model,
                     "slots": rng.permutation(slots).tolist(), "synthetic_slot": synth_slot[(item, model)]})
    return plan


DEMOGRAPHIC_FIELDS = {
    "age": "integer 18..120",
    "gender": "one of female, male, other, undisclosed",
    "handedness": "one of left, right, both, undisclosed",
    "robotics_experience": "one of none, some, expert, undisclosed",
}


def validate_demographics(data: Any) -> dict[str, Any]:
    """Check a demographics form; every field is required (``undisclosed`` is allowed)."""
    if not isinstance(data, dict):
        raise ValueError("demographics must be a JSON object")
    unknown = sorted(set(data) - set(DEMOGRAPHIC_FIELDS))
    missing = sorted(set(DEMOGRAPHIC_FIELDS) - set(data))
    if unknown or missing:
        raise ValueError(f"demographics fields: unknown {unknown}, missing {missing}; expected {DEMOGRAPHIC_FIELDS}")
    age = data["age"]
    if isinstance(age, bool) or not isinstance(age, int) or not 18 <= age <= 120:
        raise ValueError(f"age must be an integer 18..120, got {_short(age)}")
    choices = {
        "gender": {"female", "male", "other", "undisclosed"},
        "handedness": {"left", "right", "both", "undisclosed"},
        "robotics_experience": {"none", "some", "expert", "undisclosed"},
    }
    for key, allowed in choices.items():
        if not isinstance(data[key], str) or data[key] not in allowed:  # a list or object is not hashable
            raise ValueError(f"{key} must be one of {sorted(allowed)}, got {_short(data[key])}")
    return {k: data[k] for k in DEMOGRAPHIC_FIELDS}


def validate_answer(data: Any, n_options: int) -> tuple[int, int, int]:
    """``(position, choice, confidence)`` from an answer body, checked."""
    if not isinstance(data, dict):
        raise ValueError("an answer must be a JSON object {position, choice, confidence}")
    unknown = sorted(set(data) - {"position", "choice", "confidence"})
    if unknown:
        raise ValueError(f"unknown answer fields {unknown}; expected position, choice, confidence")
    vals = []
    for key, lo, hi in (("position", 0, 10_000), ("choice", 0, n_options - 1), ("confidence", 1, 5)):
        v = data.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"{key} must be an integer in {lo}..{hi}, got {_short(v)}")
        vals.append(v)
    return vals[0], vals[1], vals[2]
