"use strict";
// Draw page: strokes in canvas pixels (y down) are sent to POST /api/draw.
(function () {
  const pad = document.getElementById("pad");
  const ctx = pad.getContext("2d");
  const ERASER_R = 14;
  const MAX_ERASED = 512;  // the server's limit (backends.MAX_ERASED)
  let strokes = [];        // list of [[x, y], ...]
  let erased = [];         // list of [x, y, r]
  let current = null;
  let mode = "pen";
  const $ = (id) => document.getElementById(id);

  function pos(ev) {
    const r = pad.getBoundingClientRect();
    return [(ev.clientX - r.left) * pad.width / r.width, (ev.clientY - r.top) * pad.height / r.height];
  }
  function redraw() {
    ctx.clearRect(0, 0, pad.width, pad.height);
    ctx.lineWidth = 6; ctx.lineCap = "round"; ctx.lineJoin = "round"; ctx.strokeStyle = "#1d2a4d";
    for (const s of strokes) {
      ctx.beginPath();
      ctx.moveTo(s[0][0], s[0][1]);
      if (s.length === 1) ctx.lineTo(s[0][0] + 0.1, s[0][1]);
      for (const p of s) ctx.lineTo(p[0], p[1]);
      ctx.stroke();
    }
    $("write").disabled = strokes.length === 0;
  }
  function erase(p) {
    // The discs sent mark the erased pixels as unknown for the occluded-input inference, so every
    // disc that removes ink is sent; over empty paper one per half radius of eraser path (a disc per
    // pointer event reached the server's limit within seconds). Past the limit nothing is erased.
    const hits = strokes.some((s) => s.some((q) => Math.hypot(q[0] - p[0], q[1] - p[1]) <= ERASER_R));
    const last = erased[erased.length - 1];
    if (!hits && last && Math.hypot(p[0] - last[0], p[1] - last[1]) < ERASER_R / 2) return;
    if (erased.length >= MAX_ERASED) {
      $("status").textContent = "the eraser has covered as much as one drawing can send: clear to start again";
      return;
    }
    erased.push([p[0], p[1], ERASER_R]);
    const out = [];
    for (const s of strokes) {
      let run = [];
      for (const q of s) {
        if (Math.hypot(q[0] - p[0], q[1] - p[1]) <= ERASER_R) { if (run.length) out.push(run); run = []; }
        else run.push(q);
      }
      if (run.length) out.push(run);
    }
    strokes = out;
  }
  pad.addEventListener("pointerdown", (ev) => {
    ev.preventDefault();
    pad.setPointerCapture(ev.pointerId);
    const p = pos(ev);
    if (mode === "pen") { current = [p]; strokes.push(current); } else { current = "erase"; erase(p); }
    redraw();
  });
  pad.addEventListener("pointermove", (ev) => {
    if (!current) return;
    const p = pos(ev);
    if (current === "erase") erase(p);
    else {
      const last = current[current.length - 1];
      if (Math.hypot(p[0] - last[0], p[1] - last[1]) >= 1) current.push(p);
    }
    redraw();
  });
  const end = () => { current = null; };
  pad.addEventListener("pointerup", end);
  pad.addEventListener("pointercancel", end);

  function setMode(m) {
    mode = m;
    $("pen").classList.toggle("active", m === "pen");
    $("eraser").classList.toggle("active", m === "eraser");
  }
  $("pen").addEventListener("click", () => setMode("pen"));
  $("eraser").addEventListener("click", () => setMode("eraser"));
  $("clear").addEventListener("click", () => { strokes = []; erased = []; redraw(); $("result").classList.add("hidden"); });

  fetch("/api/backends").then((r) => r.json()).then((data) => {
    const sel = $("backend");
    for (const b of data.backends) {
      const o = document.createElement("option");
      o.value = b.name; o.textContent = b.name + (b.available ? "" : " (unavailable)");
      o.disabled = !b.available; o.title = b.description + (b.reason ? ": " + b.reason : "");
      if (b.name === data.default) o.selected = true;
      sel.appendChild(o);
    }
    const note = () => { const b = data.backends.find((x) => x.name === sel.value); $("backend-note").textContent = b ? b.description : ""; };
    sel.addEventListener("change", note); note();
  });

  $("write").addEventListener("click", async () => {
    $("write").disabled = true;
    $("status").textContent = "running the motion ...";
    $("status").className = "muted";
    try {
      const body = { strokes: strokes.map((s) => s.map((p) => [Math.round(p[0] * 10) / 10, Math.round(p[1] * 10) / 10])), erased: erased, backend: $("backend").value };
      const resp = await fetch("/api/draw", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
      const data = await resp.json();
      if (!resp.ok) throw new Error(data.error ? data.error.message : resp.statusText);
      $("kind").textContent = data.kind;
      $("image").src = data.image_png;
      $("drawn").src = data.drawn_png;
      for (const old of document.querySelectorAll("#model-images .model-image")) old.remove();
      for (const im of data.images) {
        const f = document.createElement("figure"), img = document.createElement("img"), c = document.createElement("figcaption");
        f.className = "model-image";
        img.src = im.png; img.width = 168; img.height = 168; img.alt = im.caption; c.textContent = im.caption;
        f.appendChild(img); f.appendChild(c); $("model-images").appendChild(f);
      }
      $("anim").src = data.animation_gif;
      $("anim-caption").textContent = "animation (" + data.backend + ")";
      $("neighbours").innerHTML = "";
      for (const n of data.neighbours) {
        const s = document.createElement("span"); s.textContent = n.label; s.title = "distance " + n.distance + " (" + n.sample + ")";
        $("neighbours").appendChild(s);
      }
      $("neighbours-note").textContent = data.neighbours_note;
      const m = data.metrics;
      $("metrics").textContent = "duration " + m.duration_s + " s, tracking RMSE " + m.tracking_rmse + " " + data.units + ", occluded pixels " + data.occluded_pixels +
        (m.pixel_error !== undefined ? ", pixel error " + m.pixel_error : "") + ", server time " + data.latency_ms + " ms";
      $("notes").innerHTML = "";
      for (const t of data.notes) { const li = document.createElement("li"); li.textContent = t; $("notes").appendChild(li); }
      $("result").classList.remove("hidden");
      $("result").dataset.ready = "1";
      $("status").textContent = "done";
    } catch (e) {
      $("status").textContent = "error: " + e.message;
      $("status").className = "error";
    } finally {
      $("write").disabled = strokes.length === 0;
    }
  });
  redraw();
})();
