"use strict";
// Study page (thesis 4.7.2.2): the server decides which page is shown; the page never learns the answer key.
(function () {
  const $ = (id) => document.getElementById(id);
  const LIKERT = ["very low", "low", "neutral", "high", "very high"];
  const LETTERS = "ABCDEFGH";
  let token = new URLSearchParams(location.search).get("t") || localStorage.getItem("iocgym-study-token");
  let state = null, choice = null, confidence = null;
  // everyone reads the instructions before the first page, joined here or by an invitation link
  let introSeen = false;
  let anim = { t: 0, playing: false, last: 0, duration: 1, options: [], canvases: [] };

  function show(id) {
    for (const s of ["intro", "demographics", "question", "done"]) $(s).classList.toggle("hidden", s !== id);
  }
  function message(text) { $("message").textContent = text || ""; }

  async function api(method, path, body) {
    const resp = await fetch(path, { method, headers: body ? { "Content-Type": "application/json" } : {}, body: body ? JSON.stringify(body) : undefined });
    const data = await resp.json();
    if (!resp.ok) { const err = new Error(data.error ? data.error.message : resp.statusText); err.status = resp.status; throw err; }
    return data;
  }
  function remember(tok) {
    token = tok;
    localStorage.setItem("iocgym-study-token", tok);
    history.replaceState(null, "", "/study?t=" + encodeURIComponent(tok));
  }

  async function load() {
    if (!token) { show("intro"); return; }
    try { render(await api("GET", "/api/study/" + encodeURIComponent(token))); }
    catch (e) {
      if (e.status === 404) { localStorage.removeItem("iocgym-study-token"); token = null; show("intro"); }
      message(e.message);
    }
  }

  function render(s) {
    state = s;
    document.body.dataset.stage = s.stage;
    if (s.stage === "demographics") show(introSeen ? "demographics" : "intro");
    else if (s.stage === "done") show("done");
    else if (s.stage === "question") renderQuestion(s);
  }

  function renderQuestion(s) {
    show("question");
    choice = null; confidence = null;
    $("submit").disabled = true;
    $("question").dataset.position = s.position;
    $("page-label").textContent = "Page " + (s.position + 1) + " of " + s.total;
    $("progress-bar").style.width = (100 * s.position / s.total) + "%";
    $("character").textContent = s.character;
    const box = $("options");
    box.innerHTML = "";
    anim = { t: 0, playing: false, last: 0, duration: Math.max(...s.options.map((o) => o.duration)) + 0.3, options: s.options, canvases: [] };
    s.options.forEach((opt, i) => {
      const card = document.createElement("div");
      card.className = "option"; card.dataset.index = i;
      const c = document.createElement("canvas"); c.width = 300; c.height = 300;
      const lab = document.createElement("div"); lab.textContent = LETTERS[i];
      card.appendChild(c); card.appendChild(lab); box.appendChild(card);
      anim.canvases.push(c);
      c.addEventListener("pointerenter", (ev) => { if (ev.pointerType === "mouse") play(); });
      c.addEventListener("pointerleave", (ev) => { if (ev.pointerType === "mouse") pause(); });
      c.addEventListener("pointerdown", (ev) => { if (ev.pointerType !== "mouse") { anim.playing ? pause() : play(); } });
      card.addEventListener("click", () => {
        choice = i;
        for (const el of box.children) el.classList.toggle("chosen", Number(el.dataset.index) === i);
        ready();
      });
    });
    const lk = $("likert");
    lk.innerHTML = "";
    LIKERT.forEach((name, k) => {
      const l = document.createElement("label");
      const r = document.createElement("input"); r.type = "radio"; r.name = "confidence"; r.value = k + 1;
      r.addEventListener("change", () => { confidence = k + 1; ready(); });
      l.appendChild(r); l.appendChild(document.createTextNode(" " + (k + 1) + " " + name));
      lk.appendChild(l);
    });
    drawAll();
  }
  function ready() { $("submit").disabled = choice === null || confidence === null; }

  function drawOne(c, opt, t) {
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    const pad = 30, S = c.width - 2 * pad;
    g.lineWidth = 5; g.lineCap = "round"; g.lineJoin = "round"; g.strokeStyle = "#1d2a4d";
    let tip = null;
    for (const st of opt.strokes) {
      if (!st.length || st[0][2] > t) continue;
      g.beginPath();
      g.moveTo(pad + st[0][0] * S, pad + st[0][1] * S);
      for (const p of st) { if (p[2] > t) break; g.lineTo(pad + p[0] * S, pad + p[1] * S); tip = p; }
      g.stroke();
    }
    if (tip && t < opt.duration) { g.fillStyle = "#c2410c"; g.beginPath(); g.arc(pad + tip[0] * S, pad + tip[1] * S, 7, 0, 2 * Math.PI); g.fill(); }
    if (t === 0) { g.fillStyle = "#9ca3af"; g.font = "22px system-ui"; g.textAlign = "center"; g.fillText("hover to play", c.width / 2, c.height / 2); }
  }
  function drawAll() { anim.canvases.forEach((c, i) => drawOne(c, anim.options[i], anim.t)); }
  function tick(now) {
    if (!anim.playing) return;
    anim.t = Math.min(anim.duration, anim.t + (now - anim.last) / 1000);
    anim.last = now;
    drawAll();
    if (anim.t >= anim.duration) { anim.playing = false; return; }
    requestAnimationFrame(tick);
  }
  function play() {
    if (anim.playing) return;
    if (anim.t >= anim.duration) anim.t = 0;
    anim.playing = true; anim.last = performance.now();
    requestAnimationFrame(tick);
  }
  function pause() { anim.playing = false; }
  $("replay").addEventListener("click", () => { anim.t = 0; anim.playing = false; play(); });

  $("start").addEventListener("click", async () => {
    message("");
    introSeen = true;
    if (token && state) { render(state); return; }  // an invitation: the participant exists already
    $("start").disabled = true;  // one participant per click, however often it is clicked
    try { const j = await api("POST", "/api/study/join"); remember(j.token); await load(); }
    catch (e) { message(e.message); }
    finally { $("start").disabled = false; }
  });
  $("demo-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    message("");
    const body = { age: parseInt($("age").value, 10), gender: $("gender").value, handedness: $("handedness").value, robotics_experience: $("robotics_experience").value };
    try { render((await api("POST", "/api/study/" + encodeURIComponent(token) + "/demographics", body)).state); }
    catch (e) { if (e.status === 409) await load(); message(e.message); }
  });
  $("submit").addEventListener("click", async () => {
    $("submit").disabled = true;
    message("");
    try {
      const r = await api("POST", "/api/study/" + encodeURIComponent(token) + "/answer", { position: state.position, choice: choice, confidence: confidence });
      render(r.state);
    } catch (e) {
      // 409: this page was answered meanwhile (another tab): show the server's current page
      if (e.status === 409) { await load(); message("this page was already answered (in another tab?); here is your current page"); }
      else { message(e.message); ready(); }
    }
  });
  // Going back never shows a past page: whatever the history does, the server's current page is shown.
  window.addEventListener("popstate", load);
  window.addEventListener("pageshow", (ev) => { if (ev.persisted) load(); });
  if (token) remember(token);
  load();
})();
