// Recordings page: start/stop with a name, the list (download, delete, replay report). No external code.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const S = window.Seapose;
  const BASE = "/api/v1/recordings";
  let reportName = null;
  let listed = "";

  function size(bytes) {
    if (bytes === null || bytes === undefined) return "–";
    const u = ["B", "KB", "MB", "GB"];
    let v = bytes, i = 0;
    while (v >= 1000 && i < u.length - 1) { v /= 1000; i++; }
    return (i ? v.toFixed(1) : v) + " " + u[i];
  }
  function duration(s) {
    if (s === null || s === undefined) return "–";
    const m = Math.floor(s / 60), r = s - 60 * m;
    return m ? `${m} min ${r.toFixed(0)} s` : `${r.toFixed(1)} s`;
  }
  function say(text, cls) { $("rec-msg").textContent = text || ""; $("rec-msg").className = cls || "muted"; }

  function row(r) {
    const tr = document.createElement("tr");
    tr.dataset.name = r.name;
    if (r.recording) tr.className = "live";
    const cells = [r.name, (r.started_at || "–").replace("T", " ").replace("+00:00", ""), duration(r.duration_s),
                   size(r.bytes), r.recording ? "recording…" : (r.error ? "unreadable: " + r.error :
                   (r.complete ? "complete" : "cut short (replays to its last whole chunk)"))];
    cells.forEach((c, i) => {
      const td = tr.insertCell(); td.textContent = c;
      if (i === 2 || i === 3) td.className = "num";
    });
    const ch = tr.insertCell(); ch.className = "channels";
    ch.textContent = Object.entries(r.channels || {}).map(([t, n]) => `${t} ${n}`).join(", ") || "–";
    const act = tr.insertCell();
    if (!r.recording) {
      const a = document.createElement("a");
      a.href = `${BASE}/${encodeURIComponent(r.name)}`; a.textContent = "Download"; a.className = "dl";
      a.setAttribute("download", r.name);
      const rep = document.createElement("button"); rep.textContent = "Report"; rep.className = "report";
      rep.onclick = () => report(r.name, false, true);
      const del = document.createElement("button"); del.textContent = "Delete"; del.className = "delete";
      del.onclick = async () => {
        if (del.dataset.armed !== "1") {  // a second press confirms (no pop-up)
          del.dataset.armed = "1"; del.textContent = "Really delete?"; del.classList.add("recording");
          setTimeout(() => { del.dataset.armed = ""; del.textContent = "Delete"; del.classList.remove("recording"); }, 4000);
          return;
        }
        try { await S.api("DELETE", `${BASE}/${encodeURIComponent(r.name)}`); say(`Deleted ${r.name}.`, "ok"); }
        catch (e) { say(e.message, "bad"); }
        if (reportName === r.name) { reportName = null; $("report-panel").classList.add("hidden"); }
        refresh(true);
      };
      act.append(a, " ", rep, " ", del);
    }
    return tr;
  }

  async function refresh(force) {
    let d;
    try { d = await S.api("GET", BASE); } catch (e) { say("cannot list the recordings: " + e.message, "bad"); return; }
    const cur = d.current && d.current.state === "recording" ? d.current : null;
    $("rec-start").disabled = !!cur;
    $("rec-stop").disabled = !cur;
    $("rec-live").textContent = cur ? `recording ${cur.name}: ${duration(cur.duration_s)}, ${size(cur.bytes)}` : "not recording";
    $("rec-live").className = cur ? "warn" : "muted";
    $("state").textContent = cur ? "recording" : "recordings";
    $("state").className = "pill" + (cur ? " bad" : "");
    const key = JSON.stringify(d.recordings);
    if (!force && key === listed) return;
    listed = key;
    const body = $("recs").tBodies[0];
    body.innerHTML = "";
    for (const r of d.recordings) body.appendChild(row(r));
    $("recs-empty").classList.toggle("hidden", d.recordings.length > 0);
  }

  function reportTable(sm) {
    const t = $("report-table");
    t.innerHTML = "";
    const add = (k, v) => { const r = t.insertRow(); r.insertCell().textContent = k; r.insertCell().textContent = v; };
    add("frames / with a tag pose", `${sm.frames} / ${sm.frames_with_pose}`);
    add("IMU samples", sm.imu_samples);
    add("duration / replay speed", `${duration(sm.duration_s)} / ${S.fmt(sm.speedup, 1)}× real time`);
    if (sm.filter) add("filter at the end", `${sm.filter.state}` + (sm.filter.reinitialisations !== undefined ? `, ${sm.filter.reinitialisations} reinitialisations` : ""));
    if (sm.truncated) add("file", "cut short: replayed up to its last complete chunk");
    for (const w of sm.warnings || []) add("warning", w);
    const acc = sm.accuracy;
    if (acc) {
      // the accuracy summary's numbers, by their path (arrays such as the outage windows are left to the plots)
      const rows = [];
      const walk = (o, path) => {
        for (const [k, v] of Object.entries(o)) {
          const name = (path ? path + " · " : "") + k.replaceAll("_", " ");
          if (typeof v === "number") rows.push([name, Math.abs(v) < 1 ? v.toPrecision(3) : v.toFixed(3)]);
          else if (v && typeof v === "object" && !Array.isArray(v)) walk(v, name);
        }
      };
      walk(acc, "");
      for (const [k, v] of rows.slice(0, 40)) add(k, v);
    } else add("accuracy", "no ground truth in this recording (simulated recordings have it)");
  }

  // Show the report of ``name``; ``start`` makes it again; ``orMake`` makes it when there is none yet.
  async function report(name, start, orMake) {
    reportName = name;
    $("report-panel").classList.remove("hidden");
    $("report-name").textContent = name;
    let st;
    try {
      st = start ? await S.api("POST", `${BASE}/${encodeURIComponent(name)}/report`)
        : await S.api("GET", `${BASE}/${encodeURIComponent(name)}/report`);
      if (orMake && st.state === "none") st = await S.api("POST", `${BASE}/${encodeURIComponent(name)}/report`);
    } catch (e) { $("report-state").textContent = e.message; $("report-state").className = "bad"; return; }
    if (reportName !== name) return;
    const s = $("report-state");
    s.className = st.state === "failed" ? "bad" : "muted";
    s.textContent = st.state === "running" ? `replaying through the pipeline… ${S.fmt(st.elapsed_s, 0)} s` :
      st.state === "failed" ? "failed: " + st.error : st.state === "done" ? `done in ${S.fmt(st.elapsed_s, 1)} s` : "";
    $("report-table").innerHTML = "";
    $("report-plots").innerHTML = "";
    if (st.state === "running") { setTimeout(() => report(name, false), 1000); return; }
    if (st.state === "done" || st.state === "failed") {
      const again = document.createElement("button");
      again.textContent = "Replay again"; again.id = "report-again";
      again.onclick = () => report(name, true);
      s.append(" ", again);
    }
    if (st.state === "done" && st.summary) {
      reportTable(st.summary);
      for (const p of st.plots) {
        const img = document.createElement("img");
        img.src = `${BASE}/${encodeURIComponent(name)}/report/${encodeURIComponent(p)}`; img.alt = p;
        $("report-plots").appendChild(img);
      }
    }
  }

  async function main() {
    await S.init();
    $("rec-start").onclick = async () => {
      const name = $("rec-name").value.trim();
      try {
        const st = await S.api("POST", BASE, name ? { name } : null);
        say(`Recording to ${st.name}.`, "ok");
      } catch (e) { say(e.message, "bad"); }
      refresh(true);
    };
    $("rec-stop").onclick = async () => {
      try { const st = await S.api("DELETE", BASE + "/current"); say(`Stopped: ${st.name}, ${size(st.bytes)}.`, "ok"); }
      catch (e) { say(e.message, "bad"); }
      refresh(true);
    };
    refresh(true);
    setInterval(refresh, 1000);
  }
  main();
})();
