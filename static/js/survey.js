// Survey page: record a sweep with live per-tag guidance, solve with progress, review, accept or discard. No external code.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const S = window.Seapose;
  const BASE = "/api/v1/survey";
  let timer = null;
  let lastState = null;

  function say(text, cls) { $("sv-msg").textContent = text || ""; $("sv-msg").className = cls || "muted"; }
  const xyz = (p) => p ? p.position.map((v) => v.toFixed(3)).join(", ") : "–";
  const norm = (v) => v ? Math.sqrt(v.reduce((a, b) => a + b * b, 0)) : null;
  const num = (v, k) => (v === null || v === undefined) ? "–" : Number(v).toFixed(k);

  function cells(tr, values) {
    for (const v of values) { const td = tr.insertCell(); td.textContent = v; }
  }

  function guidance(g) {
    const body = $("sv-guide").tBodies[0];
    body.innerHTML = "";
    if (!g) { $("sv-thresholds").textContent = ""; return; }
    const th = g.thresholds;
    $("sv-thresholds").textContent = `${g.frames} frames so far. A tag has enough with ${th.min_views} views ` +
      `(frames shared with another tag, of those the solver keeps) and ${th.min_spread_deg}° between its most ` +
      `different viewing directions.`;
    for (const t of g.tags) {
      const tr = body.insertRow();
      tr.dataset.id = t.id;
      tr.className = t.enough ? "enough" : "short";
      const need = [];
      if (!t.enough_views) need.push("more views");
      if (!t.enough_spread) need.push("more angles");
      cells(tr, [t.id, t.mapped ? "yes" : "new", t.frames_seen, `${t.views_expected} / ${th.min_views}`,
                 `${num(t.spread_deg, 1)}°`, t.enough ? "enough" : "needs " + need.join(", ")]);
    }
  }

  function review(res) {
    $("sv-review").classList.toggle("hidden", !res);
    const body = $("sv-result").tBodies[0];
    body.innerHTML = "";
    if (!res) return;
    const n = res.tags.filter((t) => t.status === "surveyed").length;
    $("sv-summary").textContent = `${n} tags surveyed, ${res.refused.length} refused, ${res.moved.length} moved ` +
      `against the map; ${res.frames_adjusted} frames adjusted, reprojection RMS ` +
      `${num(res.reprojection_rms_px_before, 2)} px before, ${num(res.reprojection_rms_px_after, 3)} px after. ` +
      `Gauge: ${res.gauge}.`;
    for (const t of res.tags) {
      if (t.status === "not seen") continue;
      const tr = body.insertRow();
      tr.dataset.id = t.id;
      tr.className = t.moved ? "moved" : (t.status === "refused" ? "refused" : "");
      const sp = norm(t.sigma_position_m), sr = norm(t.sigma_orientation_rad);
      cells(tr, [t.id, t.status, xyz(t.prior), xyz(t.surveyed), sp === null ? "–" : (1000 * sp).toFixed(2),
                 sr === null ? "–" : (sr * 180 / Math.PI).toFixed(3),
                 t.moved_m === null || t.moved_m === undefined ? "–" : (1000 * t.moved_m).toFixed(1),
                 num(t.turned_deg, 2), t.moved ? "MOVED" : (t.reason || (t.mapped ? "" : "new tag"))]);
    }
  }

  function steps(state) {
    const cur = { idle: "record", recording: "record", recorded: "solve", solving: "solve", failed: "solve",
                  solved: "review" }[state];
    const order = ["record", "solve", "review"];
    for (const li of document.querySelectorAll("#sv-steps li")) {
      const i = order.indexOf(li.dataset.step), c = order.indexOf(cur);
      li.className = i === c ? "current" : (i < c ? "done" : "");
    }
  }

  function show(st) {
    if (lastState === "solving" && st.state === "solved") say("Solved: review the table (and the Dashboard's 3D view), then accept or discard.", "ok");
    if (lastState === "solving" && st.state === "failed") say("The solve failed: " + st.error, "bad");
    lastState = st.state;
    steps(st.state);
    $("state").textContent = st.state === "idle" ? "survey" : st.state;
    $("state").className = "pill" + ({ recording: " bad", solving: " warn", solved: " ok", failed: " bad" }[st.state] || "");
    $("sv-start").disabled = st.state === "recording" || st.state === "solving";
    $("sv-stop").disabled = st.state !== "recording";
    $("sv-solve").disabled = !(st.state === "recorded" || st.state === "failed");
    $("sv-accept").disabled = $("sv-discard").disabled = st.state !== "solved";
    const rec = st.recorder;
    $("sv-live").textContent = st.state === "recording" ?
      `recording ${st.recording}: ${num(rec && rec.duration_s, 1)} s` :
      (st.recording ? `last survey recording: ${st.recording}` : "not recording");
    $("sv-live").className = st.state === "recording" ? "warn" : "muted";
    guidance(st.guidance);
    const p = st.progress === null || st.progress === undefined ? 0 : st.progress;
    $("sv-progress").style.width = (100 * p).toFixed(1) + "%";
    $("sv-stage").textContent = st.state === "solving" ? `${st.stage || "…"}: ${(100 * p).toFixed(0)} %` :
      st.state === "solved" ? "solved" : st.state === "failed" ? "failed: " + st.error : "";
    $("sv-stage").className = st.state === "failed" ? "bad" : "muted";
    review(st.result);
    if (st.accepted && st.state === "idle") {
      $("sv-live").textContent = `accepted the survey of ${st.accepted.recording}` +
        (st.accepted.saved_to ? ` into ${st.accepted.saved_to}` : " (in force, in memory only: this source keeps no tagmap.json)");
      $("sv-live").className = "ok";
    }
  }

  async function refresh() {
    clearTimeout(timer);
    try { show(await S.api("GET", BASE)); } catch (e) { say("cannot read the survey state: " + e.message, "bad"); }
    timer = setTimeout(refresh, 1000);
  }

  async function act(path, body, done) {
    try { const r = await S.api("POST", BASE + path, body); say(done(r), "ok"); }
    catch (e) { say(e.message, "bad"); }
    refresh();
  }

  function anchors() {
    const raw = $("sv-anchors").value.trim();
    if (!raw) return [];
    const ids = raw.split(/[\s,]+/).map(Number);
    if (ids.some((v) => !Number.isInteger(v) || v < 0)) throw new Error("anchors: tag ids separated by commas");
    return ids;
  }

  async function main() {
    await S.init();
    $("sv-start").onclick = () => act("/start", null, (r) => `Recording ${r.recording}: sweep past every tag.`);
    $("sv-stop").onclick = () => act("/stop", null, (r) => `Stopped: ${r.recording}. Solve it next.`);
    $("sv-solve").onclick = () => {
      let ids;
      try { ids = anchors(); } catch (e) { say(e.message, "bad"); return; }
      act("/solve", { anchors: ids }, () => "Solving in the background…");
    };
    $("sv-accept").onclick = () => act("/accept", null, (r) => `Accepted: the surveyed map is in force` +
      (r.tagmap.persistent ? ` and saved to ${r.tagmap.path} (the previous one is in its history).` : "."));
    $("sv-discard").onclick = () => act("/discard", null, () => "Discarded; the recording can be solved again.");
    refresh();
  }
  main();
})();
