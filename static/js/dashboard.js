// The dashboard: ONE EventSource (/api/v1/stream) drives pose, IMU, detections and status.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const S = window.Seapose;
  const plot = new TopDownPlot($("plot2d"));
  window.seaposePlot = plot;  // for the page's tests
  let nEvents = 0;
  let recording = false;
  window.seaposeStats = { pose: 0, imu: 0, detections: 0, status: 0, lastPose: null, lastImu: null };

  function poseOf(d) {
    if (!d) return null;
    if (!d.position && d.T_world_cam) d = Object.assign({}, d, d.T_world_cam);
    return d.position ? d : null;
  }
  function rpyOf(d) {
    if (d.rpy_deg) return d.rpy_deg;
    return d.orientation_wxyz ? S.quatToRpyDeg(d.orientation_wxyz) : null;
  }
  function showPose(prefix, d) {
    const p = poseOf(d);
    for (const k of ["x", "y", "z"]) $(prefix + k).textContent = p ? S.fmt(p.position["xyz".indexOf(k)], 3) : "–";
    const rpy = p ? rpyOf(p) : null;
    ["roll", "pitch", "yaw"].forEach((k, i) => { $(prefix + k).textContent = rpy ? S.fmt(rpy[i], 1) : "–"; });
    const sig = p && (p.sigma_position_m || p.position_sigma_m || (p.sigma && p.sigma.position_m));
    $(prefix + "sigma").textContent = sig ? S.fmt(Math.hypot(...sig), 3) : "–";
    return p;
  }
  function heading(q) {  // camera optical axis (cam z) projected on the world xy plane
    const [w, x, y, z] = q;
    return Math.atan2(2 * (y * z - w * x), 2 * (x * z + w * y));
  }
  // Fused and tag-only poses disagree when their distance exceeds 3 combined 1-sigma (and 1 cm).
  function disagreement(f, t) {
    const el = $("pose-disagree");
    const sf = f && f.sigma && f.sigma.position_m, st = t && (t.sigma_position_m || t.position_sigma_m);
    if (!f || !t || !sf || !st) { el.classList.add("hidden"); return; }
    const d = Math.hypot(...f.position.map((v, i) => v - t.position[i]));
    const s = Math.hypot(...sf, ...st);
    const bad = d > 3 * s && d > 0.01;
    el.classList.toggle("hidden", !bad);
    if (bad) el.textContent = `Fused and tag poses disagree: ${S.fmt(d, 3)} m apart, more than 3 × their ` +
      `combined 1σ (${S.fmt(s, 3)} m). Check the tag map and the calibration.`;
  }
  function onPose(msg) {
    window.seaposeStats.pose++;
    const f = showPose("f-", msg.fused);
    const t = showPose("t-", msg.tag);
    const att = f && f.sigma && f.sigma.attitude_rad;
    $("f-sigma-att").textContent = att ? S.fmt(S.deg(Math.hypot(...att)), 2) : "–";
    $("f-state").textContent = msg.fused && msg.fused.state ? S.filterState({ filter: {
      state: msg.fused.state, seconds_since_tag: msg.fused.seconds_since_tag } }).label : "–";
    disagreement(f, t);
    $("t-ntags").textContent = t ? (t.n_tags || (t.tag_ids || []).length) : 0;
    $("t-reproj").textContent = t ? S.fmt(t.reproj_rms_px, 2) : "–";
    const truth = poseOf(msg.truth);
    const err = (a) => (a && truth) ? S.fmt(Math.hypot(...a.position.map((v, i) => v - truth.position[i])), 3) : "–";
    $("f-err").textContent = err(f);
    $("t-err").textContent = err(t);
    if (f) plot.add("fused", f.position);
    if (t) plot.add("tag", t.position);
    if (truth) plot.add("truth", truth.position);
    const cur = f || t;
    if (cur) { plot.cam = cur.position; if (cur.orientation_wxyz) plot.heading = heading(cur.orientation_wxyz); }
    window.seaposeStats.lastPose = cur ? cur.position : null;
  }
  function onImu(r) {
    window.seaposeStats.imu++;
    window.seaposeStats.lastImu = r;
    ["x", "y", "z"].forEach((k, i) => {
      $("a-" + k).textContent = S.fmt(r.accel[i], 2);
      $("g-" + k).textContent = S.fmt(S.deg(r.gyro[i]), 2);
      $("m-" + k).textContent = S.fmt(r.mag[i], 1);
    });
    const e = S.quatToRpyDeg(r.quat_wxyz);
    $("e-r").textContent = S.fmt(e[0], 1); $("e-p").textContent = S.fmt(e[1], 1); $("e-y").textContent = S.fmt(e[2], 1);
    $("imu-temp").textContent = S.fmt(r.temp_c, 1);
    S.setLevels($("imu-levels"), r.calib);
  }
  function onStatus(st) {
    window.seaposeStats.status++;
    const pill = $("state-pill");
    const fs = S.filterState(st);
    pill.textContent = fs.label;
    pill.className = "pill " + fs.cls;
    pill.dataset.state = fs.state || "";
    recording = !!(st.recording && (st.recording.state === undefined || st.recording.state === "recording"));
    const rb = $("record-btn");
    rb.textContent = recording ? "Stop recording" : "Record";
    rb.classList.toggle("recording", recording);
  }
  // -- recovery: SSE, the video and the 3D view come back by themselves when the server does ----------
  const VIDEO_URL = "/api/v1/camera.mjpg";
  let lostAt = null;
  let videoRetry = null;
  let view3dUrl = null;
  function videoMsg(text, cls) { $("video-msg").textContent = text || ""; $("video-msg").className = cls || "muted"; }
  // The stream is encoded at the panel's size in device pixels, not the sensor's (the server
  // rounds it up, so dashboards of similar sizes share one encoding), at 15 frames a second:
  // enough to watch the tags, and half the JPEG work of the camera's 30 on the Pi.
  const VIDEO_FPS = 15;
  function videoWidth() {
    const w = Math.round(($("video").clientWidth || 0) * (window.devicePixelRatio || 1));
    return w > 0 ? w : 0;
  }
  function startVideo() {
    clearTimeout(videoRetry);
    $("video").src = `${VIDEO_URL}?width=${videoWidth()}&fps=${VIDEO_FPS}&t=${Date.now()}`;
  }
  // The <img> cannot tell why a stream failed: ask the server once, then try again shortly.
  async function videoFailed() {
    clearTimeout(videoRetry);
    try {
      const ctl = new AbortController();
      const r = await fetch(`${VIDEO_URL}?max_s=0.1&t=${Date.now()}`, { signal: ctl.signal });
      if (r.status === 503) {
        let why = "the server refused the video stream";
        try { why = (await r.json()).error || why; } catch (e) { /* not JSON */ }
        videoMsg("Video refused (503): " + why + ". Retrying…", "bad");
      } else videoMsg("Video interrupted; reconnecting…", "warn");
      ctl.abort();
    } catch (e) { videoMsg("Server unreachable; reconnecting…", "warn"); }
    videoRetry = setTimeout(startVideo, 2000);
  }
  function reload3d() { if (view3dUrl) $("view3d").src = view3dUrl; }
  function connect() {
    const es = new EventSource("/api/v1/stream");
    es.onopen = () => {
      if (lostAt !== null) {  // the server is back: restart what does not reconnect on its own
        lostAt = null;
        startVideo();
        reload3d();
      }
    };
    const wrap = (fn) => (ev) => { nEvents++; $("ev-count").textContent = nEvents; try { fn(JSON.parse(ev.data)); } catch (e) { console.error(e); } };
    es.addEventListener("pose", wrap(onPose));
    es.addEventListener("imu", wrap(onImu));
    es.addEventListener("detections", wrap((d) => { window.seaposeStats.detections++; }));
    es.addEventListener("status", wrap(onStatus));
    es.onerror = () => {
      if (lostAt === null) lostAt = Date.now();
      $("state-pill").textContent = "reconnecting…"; $("state-pill").className = "pill warn";
      $("state-pill").dataset.state = "reconnecting";
      // a refused or failed (re)connection is not retried by the browser: open a new one
      if (es.readyState === EventSource.CLOSED) setTimeout(connect, 2000);
    };
    window.seaposeEventSource = es;
  }
  async function pollHealth() {
    try {
      const st = await (await fetch("/api/v1/status")).json();
      const ws = $("warnings"); ws.innerHTML = "";
      for (const w of st.warnings || []) { const li = document.createElement("li"); li.textContent = w; ws.appendChild(li); }
      const ct = $("components");
      let html = "<tr><th>component</th><th>state</th><th>rate (Hz)</th><th>errors</th><th>last error</th></tr>";
      for (const [name, c] of Object.entries(st.components || {})) {
        const esc = (s) => String(s === null || s === undefined ? "" : s).replace(/[&<>]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" }[ch]));
        html += `<tr><td>${esc(name)}</td><td>${esc(c.state)}</td><td>${esc(c.rate_hz === undefined ? "" : S.fmt(c.rate_hz, 1))}</td>` +
                `<td>${esc(c.errors)}</td><td>${esc(c.last_error)}</td></tr>`;
      }
      ct.innerHTML = html;
      const t = st.telemetry || {};
      $("telemetry").textContent = `${S.fmt(t.cpu_percent, 0)} % / ${S.fmt(t.mem_percent, 0)} % / ` +
        (t.temperature_c === null || t.temperature_c === undefined ? "n/a" : S.fmt(t.temperature_c, 0) + " °C");
      const so = (st.streams || {}).open || {};
      $("streams").textContent = `${so.sse || 0} / ${so.mjpeg || 0}`;
      const f = st.filter || {};
      const u = f.last_update;
      let txt = f.state || "–";
      if (u) {
        txt += ` · ${u.n_tags} tags, innovation ${S.fmt(u.innovation_rms_px, 2)} px rms, ` +
               `d² ${S.fmt(u.mahalanobis, 1)} / gate ${S.fmt(u.gate, 1)}, ` + (u.accepted ? "accepted" : "rejected: " + u.reason);
      }
      if (f.reinit_count) txt += ` · reinitialised ${f.reinit_count}× (${f.reinit_reason || ""})`;
      $("innov").textContent = txt;
    } catch (e) { /* next poll */ }
  }
  async function loadTagmap() {
    try { plot.setTagmap((await (await fetch("/api/v1/tagmap")).json()).tagmap); } catch (e) { /* later */ }
  }
  async function toggleRecording() {
    try {
      if (recording) await S.api("DELETE", "/api/v1/recordings/current");
      else await S.api("POST", "/api/v1/recordings", {});
      $("record-msg").textContent = "";
    } catch (e) { $("record-msg").textContent = "Recording: " + e.message; }
  }
  async function main() {
    const info = await S.init();
    const narrow = window.matchMedia("(max-width: 900px)");
    const off = $("view3d-off");
    if (!info.viser_port) {
      off.textContent = "3D view off: the server runs without its viser port; the top-down plot below shows the same.";
      off.classList.remove("hidden");
    } else if (narrow.matches) {  // no viser on a small screen: it would not fit, and costs the phone a lot
      off.textContent = "3D view off on a narrow screen (under 900 px wide); the top-down plot below shows the same.";
      off.classList.remove("hidden");
    } else {
      view3dUrl = `${location.protocol}//${location.hostname}:${info.viser_port}/`;
      $("view3d").src = view3dUrl;
      $("view3d").classList.remove("hidden");
    }
    $("video").onerror = videoFailed;
    $("video").onload = () => videoMsg("");
    startVideo();
    if (info.features && info.features.recordings) {
      $("record-btn").classList.remove("hidden");
      $("record-btn").onclick = toggleRecording;
    }
    $("plot-truth").onchange = (e) => { plot.showTruth = e.target.checked; };
    connect();
    loadTagmap();
    pollHealth();
    setInterval(pollHealth, 2000);
    setInterval(loadTagmap, 10000);
    (function frame() { plot.draw(); requestAnimationFrame(frame); })();
  }
  main();
})();
