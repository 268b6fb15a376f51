"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const token = new URLSearchParams(location.search).get("token") || "";
  history.replaceState(null, "", "/admin?token=" + encodeURIComponent(token));
  const H = { "X-Admin-Token": token };
  async function api(method, path, body) {
    const headers = Object.assign({}, H, body ? { "Content-Type": "application/json" } : {});
    const resp = await fetch(path, { method, headers, body: body ? JSON.stringify(body) : undefined });
    const data = await resp.json();
    if (!resp.ok) throw new Error(data.error ? data.error.message : resp.statusText);
    return data;
  }
  function fmt(x, d) { return x === null || x === undefined ? "n/a" : Number(x).toFixed(d); }
  function table(rows) {
    const t = document.createElement("table");
    for (const r of rows) {
      const tr = document.createElement("tr");
      for (const c of r) { const td = document.createElement(rows.indexOf(r) === 0 ? "th" : "td"); td.textContent = c; tr.appendChild(td); }
      t.appendChild(tr);
    }
    return t;
  }
  async function refresh() {
    try {
      const s = await api("GET", "/admin/api/study");
      const cfg = s.study.config;
      $("summary").textContent = "study " + s.study.id + " \"" + s.study.name + "\": " + cfg.characters.length + " characters, " + cfg.n_options +
        " options, models " + (cfg.resolved_models || cfg.models).join(", ") + "; " + s.participants + " participants, " + s.completed + " completed, " + s.responses + " answers.";
      if (!$("config").value) {
        const c = {}; for (const k of ["name", "characters", "n_options", "models", "human_writers", "seed", "sample_rate_hz", "pen_up_s", "open_enrollment", "warp"]) c[k] = cfg[k];
        $("config").value = JSON.stringify(c, null, 1);
      }
      const notes = cfg.model_notes || {};
      for (const m in notes) { const p = document.createElement("p"); p.className = "warn"; p.textContent = m + ": " + notes[m]; $("summary").appendChild(p); }
      const r = await api("GET", "/admin/api/results");
      const box = $("results"); box.innerHTML = "";
      if (!r.report) { box.textContent = r.message; return; }
      const a = r.report.accuracy, rep = r.report;
      box.appendChild(table([
        ["test", "value", "statistic", "p", "verdict"],
        ["H1: accuracy vs chance " + fmt(rep.chance, 2) + " +/- " + fmt(rep.delta, 3) + " (TOST)", fmt(a.mean, 3) + " +/- " + fmt(a.sd, 3), "t1=" + fmt(a.t_upper, 2) + ", t2=" + fmt(a.t_lower, 2), fmt(a.p_upper, 4) + ", " + fmt(a.p_lower, 4), rep.h1_verdict],
        ["H2: confidence < 3", fmt(rep.confidence_mean, 2) + " +/- " + fmt(rep.confidence_sd, 2), "t=" + fmt(rep.confidence_t, 2), fmt(rep.confidence_p, 4), rep.h2_verdict],
        (function () {
          const ct = rep.confidence_correct_tost;
          return ["confidence on correct answers vs overall (paired TOST)", fmt(rep.confidence_correct_mean, 2) + " +/- " + fmt(rep.confidence_correct_sd, 2),
            ct ? "t1=" + fmt(ct.t_upper, 2) + ", t2=" + fmt(ct.t_lower, 2) : "", ct ? fmt(ct.p_upper, 4) + ", " + fmt(ct.p_lower, 4) : "",
            ct ? (ct.equivalent ? "equivalent" : "not shown equivalent") : "too few correct answers"];
        })(),
        ["Pearson r (characters)", fmt(rep.pearson_characters[0], 3), "", fmt(rep.pearson_characters[1], 4), ""],
      ]));
      const p = document.createElement("p"); p.className = "muted"; p.textContent = rep.n_participants + " complete participants."; box.appendChild(p);
      if (rep.notes.length) {
        const ul = document.createElement("ul"); ul.className = "muted";
        for (const n of rep.notes) { const li = document.createElement("li"); li.textContent = n; ul.appendChild(li); }
        box.appendChild(ul);
      }
      const img = await fetch("/admin/api/figure.png", { headers: H });
      if (img.ok) { $("figure").src = URL.createObjectURL(await img.blob()); $("figure").classList.remove("hidden"); }
    } catch (e) { $("message").textContent = e.message; }
  }
  async function download(fmtName) {
    const resp = await fetch("/admin/api/export?format=" + fmtName, { headers: H });
    const a = document.createElement("a"); a.href = URL.createObjectURL(await resp.blob()); a.download = "responses." + fmtName; a.click();
  }
  $("export-csv").addEventListener("click", () => download("csv"));
  $("export-json").addEventListener("click", () => download("json"));
  $("invite").addEventListener("click", async () => {
    try { const r = await api("POST", "/admin/api/invitations", { n: parseInt($("n-invite").value, 10) }); $("invites").value = r.urls.map((u) => location.origin + u).join("\n"); refresh(); }
    catch (e) { $("message").textContent = e.message; }
  });
  $("create").addEventListener("click", async () => {
    $("create-msg").textContent = "building stimuli ...";
    try { const cfg = JSON.parse($("config").value); const r = await api("POST", "/admin/api/study", cfg); $("create-msg").textContent = "study " + r.study.id + " created"; refresh(); }
    catch (e) { $("create-msg").textContent = ""; $("message").textContent = e.message; }
  });
  refresh();
})();
