"""The iocgym studio web app (WSGI, Flask): Draw (thesis 5.6.4) and Study (thesis 4.7.2.2).

``create_app(db_path, admin_token)`` builds the app; ``serve(...)`` runs it with waitress
(``iocgym serve``). Pages are plain HTML/JS/CSS from ``static/`` (no build step).

HTTP API (JSON in, JSON out; errors are ``{"error": {"status": int, "message": str}}`` with
the matching status code):

=========================================  ===================================================
``GET  /api/health``                        liveness
``GET  /api/backends``                      Draw backends and whether each is available
``POST /api/draw``                          ``{strokes, erased?, backend?}`` -> image, motion,
                                            animation (GIF data URL), neighbours
``POST /api/study/join``                    a fresh participant token (open enrollment only)
``GET  /api/study/<token>``                 the participant's current page (never the key)
``POST /api/study/<token>/demographics``    the demographics form, once
``POST /api/study/<token>/answer``          ``{position, choice, confidence}`` for the current
                                            page; a retry of the same answer is idempotent,
                                            another answer to a past page (going back) and an
                                            answer to a later page (skipping) get 409
``GET  /admin/api/study``                   researcher: configuration and counts
``POST /admin/api/study``                   researcher: a new study from a configuration
                                            (it replaces the active one, see below)
``POST /admin/api/invitations``             researcher: ``{n}`` participant tokens
``GET  /admin/api/results``                 researcher: the 4.7.2.2 statistics
``GET  /admin/api/export?format=csv|json``  researcher: every response with its answer key
                                            and what was shown (``synthetic_option``,
                                            ``shown_slots``)
``GET  /admin/api/figure.png``              researcher: the Fig. 4.17-style plot (409 until
                                            the statistics can be computed)
=========================================  ===================================================

A request that needs a data set the server lacks (UJI v1, for the study's stimuli) gets 503 with a
message saying how to get it; ``/api/draw`` still executes the drawing then, with an empty
``neighbours`` list and a ``neighbours_note`` saying why.

Researcher endpoints and the ``/admin`` page need the admin token (header ``X-Admin-Token``
or ``?token=``), compared in constant time; without it they answer 403.

Replaced studies: a new study (``POST /admin/api/study``) becomes the active one, which new
participants join and invitations are issued for. Participants of a replaced study keep their
tokens and can finish it: their answers are still stored (a participant's answer is never
lost), under the study they joined. The researcher endpoints that read one study (``GET
/admin/api/study``, ``/admin/api/results``, ``/admin/api/export``, ``/admin/api/figure.png``)
read the active study by default and any other with ``?study=<id>`` (the ids are listed by ``GET
/admin/api/study`` under ``studies``); an unknown id answers 404, one that is not an integer 400.
``iocgym study analyze --study <id>`` does the same from the command line.
"""

from __future__ import annotations

import base64
import csv
import hmac
import io
import json
import re
import secrets
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from flask import Flask, Response, jsonify, request, send_from_directory
from PIL import Image
from werkzeug.exceptions import BadRequest, HTTPException

from iocgym.studio import backends as backend_mod
from iocgym.studio import baxter_backend
from iocgym.studio.db import StudioDB
from iocgym.studio.study import (
    MODEL_NOTES,
    StudyConfig,
    build_stimuli,
    new_token,
    participant_plan,
    valid_token,
    validate_answer,
    validate_demographics,
)

STATIC = Path(__file__).resolve().parent / "static"
_NUMBER_WORDS = {2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight"}
MAX_BODY = 1 << 20
TRANSPORT_MAX_BODY = 16 * MAX_BODY
"""waitress's own body limit: above :data:`MAX_BODY`, so a body just over the API's limit reaches
the app and gets its JSON 413 (waitress answers larger ones with a plain-text 413 without buffering them)."""
NEIGHBOUR_NOTE = ("nearest UJI v1 characters by 28x28 image distance (the assoc-vae backend lists its "
                  "AssocVAE latent-space neighbours instead)")


class APIError(Exception):
    """An error answered as JSON with ``status``."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def _png_data_url(image: np.ndarray, upscale: int = 1) -> str:
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = (np.clip(arr, 0.0, 1.0) * 255).round().astype(np.uint8)
    img = Image.fromarray(arr)
    if upscale > 1:
        img = img.resize((img.width * upscale, img.height * upscale), Image.NEAREST)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class Studio:
    """State shared by the request handlers: database, backends, neighbours, stimulus cache."""

    def __init__(self, db: StudioDB, admin_token: str, default_config: StudyConfig | None = None,
                 backend_specs: dict[str, backend_mod.BackendSpec] | None = None) -> None:
        self.db = db
        self.backend_specs = dict(backend_mod.BACKENDS if backend_specs is None else backend_specs)
        self.default_config = default_config or StudyConfig()
        self.admin_token = admin_token
        self.neighbours = backend_mod.ImageNeighbours()
        self._backends: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._study_lock = threading.Lock()
        self._stimuli: dict[int, dict[tuple[int, int], dict[str, Any]]] = {}

    def backend(self, name: str) -> Any:
        if name not in self.backend_specs:
            raise APIError(400, f"unknown backend {name!r}; available: {', '.join(self.backend_specs)}")
        spec = self.backend_specs[name]
        ok, reason = spec.available()
        if not ok:
            raise APIError(503, f"backend {name!r} is not available: {reason}")
        with self._lock:
            if name not in self._backends:
                try:
                    self._backends[name] = spec.factory()
                except ValueError as exc:  # e.g. an unreadable model file: the server's fault, not the request's
                    raise APIError(503, f"backend {name!r} could not start: {exc}") from exc
            return self._backends[name]

    def close(self) -> None:
        for b in self._backends.values():
            close = getattr(b, "close", None)
            if close is not None:
                close()
        self._backends.clear()

    def ensure_study(self) -> dict[str, Any]:
        """The active study, creating ``default_config``'s (default: the thesis design) on first use."""
        study = self.db.active_study()
        if study is not None:
            return study
        with self._study_lock:
            study = self.db.active_study()
            if study is None:
                self.create_study(self.default_config)
                study = self.db.active_study()
        return study

    def create_study(self, config: StudyConfig, progress: Any = None) -> int:
        stimuli = build_stimuli(config, progress=progress)
        stored = config.to_dict()
        stored["resolved_models"] = config.resolved_models()
        stored["model_notes"] = {m: MODEL_NOTES[m] for m in stored["resolved_models"] if m in MODEL_NOTES}
        return self.db.create_study(config.name, stored, stimuli)

    def _stimulus_table(self, study_id: int) -> dict[tuple[int, int], dict[str, Any]]:
        with self._lock:
            if study_id not in self._stimuli:
                rows = self.db.stimuli(study_id)
                if not rows:
                    raise APIError(500, f"study {study_id} has no stimuli")
                self._stimuli[study_id] = {(s["item"], s["slot"]): s for s in rows}
            return self._stimuli[study_id]

    def stimulus(self, study_id: int, item: int, slot: int) -> dict[str, Any]:
        return self._stimulus_table(study_id)[(item, slot)]

    def new_participant(self, study: dict[str, Any]) -> str:
        """Store a participant of ``study`` with a fresh randomized plan; return its token."""
        stimuli = list(self._stimulus_table(study["id"]).values())
        cfg = StudyConfig.from_dict({k: v for k, v in study["config"].items() if k in StudyConfig.__dataclass_fields__})
        tok = new_token()
        self.db.add_participant(tok, study["id"], participant_plan(cfg, stimuli, np.random.default_rng(secrets.randbits(128))))
        return tok


def create_app(db_path: str | Path | None = None, admin_token: str | None = None,
               study_config: StudyConfig | dict[str, Any] | None = None,
               assoc_vae: str | Path | None = None) -> Flask:
    """The studio app on the database ``db_path`` (default under the cache home).

    ``study_config`` is the study created when the database has no active one (default: the
    thesis design, :class:`StudyConfig`); ``admin_token`` defaults to a fresh random token;
    ``assoc_vae`` is the checkpoint of the ``"assoc-vae"`` Draw backend (default:
    :func:`iocgym.studio.baxter_backend.default_checkpoint`).
    """
    if assoc_vae is not None and not Path(assoc_vae).expanduser().is_file():
        raise ValueError(f"no AssocVAE checkpoint at {assoc_vae}")
    specs = {**backend_mod.BACKENDS, "assoc-vae": baxter_backend.backend_spec(assoc_vae)}
    if specs["assoc-vae"].available()[0]:
        import torch  # noqa: F401  (now, before any MuJoCo GL context: a torch with triton can crash after one)
    if isinstance(study_config, dict):
        study_config = StudyConfig.from_dict(study_config)
    if study_config is not None and not isinstance(study_config, StudyConfig):
        raise ValueError(f"study_config must be a StudyConfig or a dict of its fields (a JSON object), "
                         f"got {type(study_config).__name__} {study_config!r}")
    if study_config is not None:
        study_config.validate()
    app = Flask("iocgym.studio", static_folder=None)
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    token = admin_token or secrets.token_urlsafe(24)
    if len(token) < 16:
        raise ValueError("the admin token must have at least 16 characters")
    studio = Studio(StudioDB(db_path), token, study_config, specs)
    app.extensions["iocgym_studio"] = studio
    app.config["ADMIN_TOKEN"] = token

    # ---------------------------------------------------------------- plumbing
    def body() -> Any:
        if request.content_length is not None and request.content_length > MAX_BODY:
            raise APIError(413, f"request body larger than {MAX_BODY} bytes")
        if not request.is_json:
            raise APIError(400, "the request body must be JSON (Content-Type: application/json)")
        raw = request.get_data(cache=True)  # over MAX_CONTENT_LENGTH: werkzeug's 413, answered as JSON below
        try:
            data = json.loads(raw)
        except RecursionError:
            raise APIError(400, "the JSON body is nested too deeply") from None
        except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, Python's limit on integer digits
            raise APIError(400, f"the request body is not valid JSON: {str(exc)[:200]}") from None
        if data is None:
            raise APIError(400, "the request body must be a JSON object or array, got null")
        return data

    def is_admin() -> bool:
        given = request.headers.get("X-Admin-Token") or request.args.get("token") or ""
        return hmac.compare_digest(given.encode("utf-8", "replace"), token.encode())

    def require_admin() -> None:
        if not is_admin():
            raise APIError(403, "this page needs the researcher's admin token (printed when the server started)")

    def selected_study() -> dict[str, Any]:
        """The study a researcher endpoint reads: ``?study=<id>``, else the active one."""
        raw = request.args.get("study")
        if raw is None:
            return studio.ensure_study()
        if re.fullmatch(r"-?[0-9]+", raw) is None:
            raise APIError(400, f"study must be a study id (an integer), got {raw[:40]!r}")
        known = [s["id"] for s in studio.db.studies()]
        study_id = int(raw) if len(raw) <= 20 else None  # longer: no SQLite id, and int() may refuse it
        if study_id not in known:
            raise APIError(404, f"no study {raw[:40]}; the studies are {known}")
        return studio.db.study(study_id)

    def participant(tok: str) -> dict[str, Any]:
        if not valid_token(tok):
            raise APIError(404, "unknown participant token")
        p = studio.db.participant(tok)
        if p is None:
            raise APIError(404, "unknown participant token")
        return p

    @app.before_request
    def _check_host():
        # on a loopback binding (see trust_loopback) any other Host header is a 400: a DNS-rebinding
        # page cannot talk to the local server
        if app.config.get(LOOPBACK_ONLY):
            header = request.headers.get("Host", "")
            if host_name(header) not in LOOPBACK_HOST_NAMES:
                raise BadRequest(f"Host {header!r} is not trusted.")

    @app.errorhandler(APIError)
    def _api_error(exc: APIError):
        return jsonify({"error": {"status": exc.status, "message": exc.message}}), exc.status

    @app.errorhandler(ValueError)
    def _value_error(exc: ValueError):
        return jsonify({"error": {"status": 400, "message": str(exc)}}), 400

    @app.errorhandler(FileNotFoundError)
    def _missing_data(exc: FileNotFoundError):
        # a data set the server lacks (UJI v1 for the study's stimuli): the server's fault, not the
        # request's; the message says how to get it (it had been a bare 500)
        return jsonify({"error": {"status": 503, "message": f"the server is missing data: {exc}"}}), 503

    @app.errorhandler(HTTPException)
    def _http_error(exc: HTTPException):
        if request.path.startswith("/api/") or request.path.startswith("/admin"):
            return jsonify({"error": {"status": exc.code, "message": exc.description}}), exc.code
        return exc

    @app.after_request
    def _headers(resp: Response) -> Response:
        resp.headers.setdefault(
            "Content-Security-Policy",
            "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; script-src 'self'; object-src 'none'; frame-ancestors 'none'",
        )
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        resp.headers.setdefault("Referrer-Policy", "no-referrer")
        if request.path.startswith("/api/") or request.path.startswith("/admin"):
            resp.headers.setdefault("Cache-Control", "no-store")
        return resp

    # ---------------------------------------------------------------- pages
    @app.get("/")
    def index():
        return send_from_directory(STATIC, "index.html")

    @app.get("/draw")
    def draw_page():
        return send_from_directory(STATIC, "draw.html")

    @app.get("/study")
    def study_page():
        # the intro says how many motions a page shows: the active study's n_options (the design's before one exists)
        study = studio.db.active_study()
        n = int(study["config"]["n_options"]) if study is not None else int(studio.default_config.n_options)
        page = (STATIC / "study.html").read_text(encoding="utf-8").replace(
            '<span id="n-options">five</span>', f'<span id="n-options">{_NUMBER_WORDS.get(n, str(n))}</span>')
        return Response(page, mimetype="text/html")

    @app.get("/admin")
    def admin_page():
        if not is_admin():
            return Response(
                "<!doctype html><meta charset=utf-8><title>403 Forbidden</title><h1>403 Forbidden</h1>"
                "<p>The researcher pages need the admin token printed when <code>iocgym serve</code> started.</p>",
                status=403, mimetype="text/html",
            )
        return send_from_directory(STATIC, "admin.html")

    @app.get("/static/<path:name>")
    def static_file(name: str):
        return send_from_directory(STATIC, name)

    # ---------------------------------------------------------------- draw
    @app.get("/api/health")
    def health():
        return jsonify({"ok": True})

    @app.get("/api/backends")
    def backends():
        return jsonify({"backends": backend_mod.backend_status(studio.backend_specs),
                        "default": backend_mod.default_backend(studio.backend_specs)})

    @app.post("/api/draw")
    def draw():
        t0 = time.perf_counter()
        data = body()
        name = data.get("backend") if isinstance(data, dict) else None
        if name is None or name == "":  # "" is the page's select before /api/backends answered
            name = backend_mod.default_backend(studio.backend_specs)
        if not isinstance(name, str):
            raise APIError(400, "backend must be a string")
        req = backend_mod.prepare_request(data)
        backend = studio.backend(name)
        result = backend.run(req)
        drawn = result.drawn_strokes()
        drawn_image = backend_mod.render_image(drawn) if drawn and float(np.ptp(np.concatenate(drawn), axis=0).max()) > 0 else np.zeros_like(req.image)
        gif = backend_mod.encode_gif(result.frames, result.fps)
        step = max(1, len(result.trace) // 400)
        neighbours, neighbours_note = result.neighbours, result.neighbours_note
        if neighbours is None:
            try:
                neighbours, neighbours_note = studio.neighbours.query(req.image, 3), NEIGHBOUR_NOTE
            except FileNotFoundError as exc:  # no UJI v1 here: the drawing was executed, only the look-up is missing
                neighbours, neighbours_note = [], f"no nearest UJI v1 characters: {exc}"
        return jsonify({
            "backend": result.backend,
            "kind": result.kind,
            "notes": result.notes,
            "metrics": {k: (None if not np.isfinite(v) else round(float(v), 5)) for k, v in result.metrics.items()},
            "units": result.units,
            "image": np.round(req.image, 3).tolist(),
            "image_png": _png_data_url(req.image, 6),
            "occluded_pixels": int(req.occlusion.sum()),
            "drawn_png": _png_data_url(drawn_image, 6),
            "animation_gif": "data:image/gif;base64," + base64.b64encode(gif).decode("ascii"),
            "reference": np.round(result.reference[::step], 5).tolist(),
            "trace": np.round(result.trace[::step], 5).tolist(),
            "trace_pen_down": result.trace_pen_down[::step].astype(bool).tolist(),
            "dt": result.dt * step,
            "neighbours": neighbours,
            "neighbours_note": neighbours_note,
            "images": [{"caption": caption, "png": _png_data_url(img, 6)} for caption, img in result.images],
            "latency_ms": round(1000 * (time.perf_counter() - t0), 1),
        })

    # ---------------------------------------------------------------- study (participants)
    def state_of(p: dict[str, Any]) -> dict[str, Any]:
        plan = p["plan"]
        study = studio.db.study(p["study_id"])
        n_options = int(study["config"]["n_options"])
        out: dict[str, Any] = {"token": p["token"], "position": int(p["position"]), "total": len(plan), "n_options": n_options}
        if p["demographics"] is None:
            out["stage"] = "demographics"
        elif p["position"] >= len(plan):
            out["stage"] = "done"
        else:
            page = plan[p["position"]]
            out["stage"] = "question"
            out["character"] = page["character"]
            out["options"] = [studio.stimulus(p["study_id"], int(page["item"]), int(s))["payload"] for s in page["slots"]]
        return out

    @app.post("/api/study/join")
    def join():
        study = studio.ensure_study()
        if study["config"].get("open_enrollment", True) is not True:  # a config stored before the type check may hold "false"
            raise APIError(403, "this study takes invited participants only (ask the researcher for a link)")
        tok = studio.new_participant(study)
        return jsonify({"token": tok, "url": f"/study?t={tok}"}), 201

    @app.get("/api/study/<tok>")
    def study_state(tok: str):
        return jsonify(state_of(participant(tok)))

    @app.post("/api/study/<tok>/demographics")
    def demographics(tok: str):
        participant(tok)
        demo = validate_demographics(body())
        status = studio.db.set_demographics(tok, demo)
        if status == "conflict":
            raise APIError(409, "the demographics were already submitted and cannot be changed")
        return jsonify({"status": status, "state": state_of(participant(tok))})

    @app.post("/api/study/<tok>/answer")
    def answer(tok: str):
        p = participant(tok)
        study = studio.db.study(p["study_id"])
        position, choice, confidence = validate_answer(body(), int(study["config"]["n_options"]))
        status, info = studio.db.record_answer(tok, position, choice, confidence)
        if status == "conflict":
            raise APIError(409, f"page {position + 1} was already answered; going back to change an answer is not allowed")
        if status == "out_of_order":
            raise APIError(409, f"page {position + 1} is not the current page ({info['position'] + 1}); skipping is not allowed")
        if status == "no_demographics":
            raise APIError(409, "submit the demographics page first")
        if status == "finished":
            raise APIError(409, "the questionnaire is already complete")
        return jsonify({"status": status, "state": state_of(participant(tok))})

    # ---------------------------------------------------------------- researcher
    @app.get("/admin/api/study")
    def admin_study():
        """Configuration and counts of the active study, or of ``?study=<id>``; ``studies``
        lists every study (id, name, created, active)."""
        require_admin()
        study = selected_study()
        parts = studio.db.participants(study["id"])
        return jsonify({
            "study": study,
            "participants": len(parts),
            "completed": sum(1 for p in parts if p["finished"] is not None),
            "responses": len(studio.db.responses(study["id"])),
            "studies": studio.db.studies(),
        })

    @app.post("/admin/api/study")
    def admin_new_study():
        """A new study from a configuration; it becomes the active one. The replaced study's
        participants can still answer and their answers are stored: read them with
        ``?study=<id>`` on the researcher endpoints."""
        require_admin()
        cfg = StudyConfig.from_dict(body())
        study_id = studio.create_study(cfg)
        return jsonify({"study": studio.db.study(study_id)}), 201

    @app.post("/admin/api/invitations")
    def admin_invitations():
        require_admin()
        data = body()
        unknown = sorted(set(data) - {"n"}) if isinstance(data, dict) else []
        if unknown:
            raise APIError(400, f"unknown fields {unknown}; allowed: n")
        n = data.get("n") if isinstance(data, dict) else None
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1000:
            raise APIError(400, "n must be an integer in 1..1000")
        study = studio.ensure_study()
        tokens = [studio.new_participant(study) for _ in range(n)]
        return jsonify({"tokens": tokens, "urls": [f"/study?t={t}" for t in tokens]}), 201

    @app.get("/admin/api/results")
    def admin_results():
        """The statistics of the active study or ``?study=<id>``; while they cannot be computed
        (too few responses) ``report`` is null and ``message`` says why."""
        require_admin()
        from iocgym.studio.analysis import analyze_db

        study = selected_study()
        try:
            report = analyze_db(studio.db, study_id=study["id"])
        except ValueError as exc:
            return jsonify({"study": study["id"], "report": None, "message": str(exc)})
        return jsonify({"study": study["id"], "report": report.to_dict()})

    @app.get("/admin/api/figure.png")
    def admin_figure():
        """The Fig. 4.17-style PNG of the active study or ``?study=<id>``.

        While the statistics cannot be computed (too few responses; ``/admin/api/results``
        then has ``report: null``) there is no figure yet: 409 with the same explanation as
        the results' ``message``, as JSON. The request was fine; the study's state is not.
        """
        require_admin()
        from iocgym.studio.analysis import analyze_db, figure_png

        study = selected_study()
        try:
            report = analyze_db(studio.db, study_id=study["id"])
        except ValueError as exc:
            raise APIError(409, f"no figure yet for study {study['id']}: {exc}") from None
        return Response(figure_png(report), mimetype="image/png")

    @app.get("/admin/api/export")
    def admin_export():
        """Every response of the active study or ``?study=<id>``, with the answer key: per response
        also ``synthetic_option`` (the option, 0-based, that held the robot's sample) and
        ``shown_slots`` (the stimulus slot shown as each option, from the participant's plan), so that
        position effects can be checked from the export alone."""
        require_admin()
        fmt = request.args.get("format", "json")
        if fmt not in ("json", "csv"):
            raise APIError(400, f"format must be json or csv, got {fmt!r}")
        study = selected_study()
        rows = studio.db.responses(study["id"])
        participants = studio.db.participants(study["id"])
        demo = {p["token"]: p["demographics"] or {} for p in participants}
        plans = {p["token"]: p["plan"] for p in participants}
        for r in rows:
            page = plans[r["token"]][int(r["position"])]
            r["synthetic_option"] = page["slots"].index(page["synthetic_slot"])
            r["shown_slots"] = page["slots"] if fmt == "json" else json.dumps(page["slots"])
            r.update({f"demographics_{k}": v for k, v in demo.get(r["token"], {}).items()})
        if fmt == "json":
            return jsonify({"study": study, "responses": rows, "stimuli": [{k: v for k, v in s.items() if k != "payload"} for s in studio.db.stimuli(study["id"])]})
        buf = io.StringIO()
        cols = sorted({k for r in rows for k in r}, key=lambda k: (k.startswith("demographics_"), k))
        writer = csv.DictWriter(buf, fieldnames=cols or ["token"])
        writer.writeheader()
        writer.writerows(rows)
        return Response(buf.getvalue(), mimetype="text/csv", headers={"Content-Disposition": "attachment; filename=responses.csv"})

    return app


LOOPBACK = ("127.0.0.1", "localhost", "::1")
LOOPBACK_HOST_NAMES = ("127.0.0.1", "localhost", "[::1]")
LOOPBACK_ONLY = "IOCGYM_LOOPBACK_ONLY"


def host_name(header: str) -> str:
    """The host of a ``Host`` header without its port, lower case: ``"[::1]:8000"`` -> ``"[::1]"``."""
    h = header.strip().lower()
    if h.startswith("["):
        end = h.find("]")
        return h[: end + 1] if end > 0 else h
    return h.partition(":")[0]


def trust_loopback(app: Flask, host: str) -> None:
    """On a loopback binding, accept only loopback ``Host`` headers. (Not Flask's ``TRUSTED_HOSTS``:
    werkzeug cuts each entry at its first ``:``, so no IPv6 entry can match ``[::1]``.)"""
    if host in LOOPBACK:
        app.config[LOOPBACK_ONLY] = True


def base_url(host: str, port: int) -> str:
    """``http://host:port`` with an IPv6 host in brackets."""
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def serve(host: str = "127.0.0.1", port: int = 8000, db_path: str | Path | None = None, admin_token: str | None = None,
          threads: int = 8, warm: bool = True, study_config: StudyConfig | dict[str, Any] | None = None,
          assoc_vae: str | Path | None = None) -> None:
    """Run the studio with waitress until interrupted; print the URLs and the admin token."""
    from waitress import create_server

    app = create_app(db_path, admin_token, study_config, assoc_vae=assoc_vae)
    trust_loopback(app, host)
    studio: Studio = app.extensions["iocgym_studio"]
    if studio.db.active_study() is None:
        models = studio.default_config.resolved_models()
        print(f"building the study's stimuli ({len(studio.default_config.characters)} characters, models {', '.join(models)}) ...", flush=True)

        def progress(done: int, total: int, label: str) -> None:
            print(f"  {done}/{total} {label!r}", flush=True)

        studio.create_study(studio.default_config, progress=progress)
    if warm:
        threading.Thread(target=studio.neighbours.load, daemon=True).start()
    server = create_server(app, host=host, port=port, threads=threads, max_request_body_size=TRANSPORT_MAX_BODY)
    base = base_url(host, server.effective_port)
    print(f"iocgym studio on {base}  (database {studio.db.path})")
    print(f"  draw:   {base}/draw")
    print(f"  study:  {base}/study")
    print(f"  admin:  {base}/admin?token={app.config['ADMIN_TOKEN']}")
    for b in backend_mod.backend_status(studio.backend_specs):
        print(f"  draw backend {b['name']}: " + ("available" if b["available"] else f"unavailable ({b['reason']})"))
    if host not in LOOPBACK:
        print(f"  warning: listening on {host}, reachable from other machines")
    try:
        server.run()
    finally:
        studio.close()


class ServerThread:
    """Run an app with waitress on a background thread (tests, notebooks): a context manager.

    ``with ServerThread(app) as server: urlopen(server.url + "/api/health")``; port 0 (default)
    picks a free port on ``host``.
    """

    def __init__(self, app: Flask, host: str = "127.0.0.1", port: int = 0, threads: int = 8) -> None:
        from waitress import create_server

        self.app = app
        trust_loopback(app, host)
        self.server = create_server(app, host=host, port=port, threads=threads, max_request_body_size=TRANSPORT_MAX_BODY)
        self.url = base_url(host, self.server.effective_port)
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="iocgym-studio", daemon=True)

    def _serve(self) -> None:
        try:
            self.server.run()
        except OSError:
            # close() from another thread can shut the sockets during the loop's select (EBADF)
            if not self._closing.is_set():
                raise

    def __enter__(self) -> "ServerThread":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stop serving, wait for the thread, close the app's backends and database connections."""
        self._closing.set()
        self.server.close()
        self.server.task_dispatcher.shutdown()
        self._thread.join(timeout=10)
        studio: Studio = self.app.extensions["iocgym_studio"]
        studio.close()
        studio.db.close()
