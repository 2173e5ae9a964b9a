// The BNO055 wizard page: polls /api/v1/wizards/imu (open to read; actions ask for the token), draws the rig.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const S = window.Seapose;
  const FACES = ["+x", "-x", "+y", "-y", "+z", "-z"];
  let state = null;

  function rotate(q, v) {  // v' = q v q*
    const [w, x, y, z] = q;
    const [vx, vy, vz] = v;
    const tx = 2 * (y * vz - z * vy), ty = 2 * (z * vx - x * vz), tz = 2 * (x * vy - y * vx);
    return [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)];
  }
  // A box (the housing) with the camera face marked, painted back to front: earth frame z up.
  function drawModel(q) {
    const c = $("model"), g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    if (!q) return;
    const hx = 1.2, hy = 0.7, hz = 0.35;
    const V = [];
    for (const sx of [-1, 1]) for (const sy of [-1, 1]) for (const sz of [-1, 1]) V.push([sx * hx, sy * hy, sz * hz]);
    const faces = [  // vertex indices, colour, outward normal
      [[4, 5, 7, 6], "#2f81f7", [1, 0, 0]], [[0, 2, 3, 1], "#444c56", [-1, 0, 0]],
      [[2, 6, 7, 3], "#3fb950", [0, 1, 0]], [[0, 1, 5, 4], "#57606a", [0, -1, 0]],
      [[1, 3, 7, 5], "#d29922", [0, 0, 1]], [[0, 4, 6, 2], "#6e7681", [0, 0, -1]],
    ];
    // view: camera looking from (-1, -1.6, 1) towards the origin (isometric-ish)
    const view = (p) => {
      const [x, y, z] = p;
      const u = 0.85 * x - 0.53 * y, v = 0.3 * x + 0.48 * y + 0.82 * z, d = -0.43 * x - 0.69 * y + 0.57 * z;
      return [c.width / 2 + 90 * u, c.height / 2 - 90 * v, d];
    };
    const P = V.map((p) => view(rotate(q, p)));
    const order = faces.map((f) => [f, f[0].reduce((s, i) => s + P[i][2], 0) / 4]).sort((a, b) => a[1] - b[1]);
    for (const [[idx, col]] of order) {
      g.beginPath(); g.moveTo(P[idx[0]][0], P[idx[0]][1]);
      for (const i of idx.slice(1)) g.lineTo(P[i][0], P[i][1]);
      g.closePath(); g.fillStyle = col; g.globalAlpha = 0.9; g.fill(); g.globalAlpha = 1;
      g.strokeStyle = "#000"; g.stroke();
    }
    const axes = [[[1.8, 0, 0], "#f85149", "x"], [[0, 1.4, 0], "#3fb950", "y"], [[0, 0, 1.0], "#2f81f7", "z"]];
    const o = view([0, 0, 0]);
    for (const [a, col, name] of axes) {
      const p = view(rotate(q, a));
      g.strokeStyle = col; g.lineWidth = 2; g.beginPath(); g.moveTo(o[0], o[1]); g.lineTo(p[0], p[1]); g.stroke();
      g.fillStyle = col; g.fillText(name, p[0] + 3, p[1]);
    }
    g.lineWidth = 1;
  }
  function drawHistory(h) {
    const c = $("history"), g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    if (!h || !h.t_s.length) return;
    const t0 = h.t_s[0], t1 = Math.max(h.t_s[h.t_s.length - 1], t0 + 1);
    const cols = { sys: "#e6edf3", gyro: "#2f81f7", accel: "#d29922", mag: "#a371f7" };
    Object.entries(cols).forEach(([k, col], j) => {
      g.strokeStyle = col; g.beginPath();
      h.t_s.forEach((t, i) => {
        const x = (t - t0) / (t1 - t0) * (c.width - 10) + 5, y = c.height - 8 - h[k][i] / 3 * (c.height - 16) - j;
        if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
      });
      g.stroke();
      g.fillStyle = col; g.fillText(k, 5 + j * 40, 12);
    });
  }
  function render(st) {
    state = st;
    const ol = $("steps"); ol.innerHTML = "";
    for (const s of st.steps) {
      const li = document.createElement("li");
      li.className = (s.done ? "done " : "") + (s.current ? "current" : "");
      li.dataset.step = s.id;
      li.innerHTML = `<b></b> <span class="muted">level <span class="lvl"></span>/3</span><div class="do"></div>` +
                     `<div class="muted wait"></div>`;
      li.querySelector("b").textContent = (s.done ? "✓ " : "") + s.title;
      li.querySelector(".lvl").textContent = s.level;
      li.querySelector(".do").textContent = s.do;
      li.querySelector(".wait").textContent = s.done ? "done" : "waiting for " + s.waiting_for;
      ol.appendChild(li);
    }
    $("complete").classList.toggle("hidden", !st.complete);
    const fd = $("faces"); fd.innerHTML = "";
    for (const f of FACES) {
      const d = document.createElement("div");
      d.textContent = f + " up"; d.dataset.face = f;
      d.className = (st.faces[f] ? "done " : "") + (st.face_up === f ? "up" : "");
      fd.appendChild(d);
    }
    $("face-up").textContent = st.face_up || "between faces";
    $("face-hold").textContent = S.fmt(st.face_hold_s, 1);
    $("face-need").textContent = S.fmt(st.face_hold_needed_s, 0);
    $("still").textContent = S.fmt(st.still_s, 1);
    S.setLevels($("levels"), st.levels);
    drawHistory(st.history);
    drawModel(st.display_quat_wxyz);
    $("straight-note").classList.toggle("hidden", !st.straightened);
    if (st.display_quat_wxyz) $("rpy").textContent = S.quatToRpyDeg(st.display_quat_wxyz).map((v) => v.toFixed(1)).join(" / ");
    $("power-warning").textContent = "Warning: " + st.warning;
    const sim = st.simulated_motion;
    $("sim-panel").classList.toggle("hidden", !sim);
    if (sim) {
      const names = { still: "holding still", figure8: "figure-eights", faces: "six faces" };
      for (const b of document.querySelectorAll("#sim-panel button")) {
        b.classList.toggle("on", (sim.gesture || "dive") === b.dataset.motion);
      }
      $("sim-now").textContent = !sim.gesture ? "The sensor follows the simulated dive." :
        `Now: ${names[sim.gesture]}, ${S.fmt(sim.t_s, 0)} s` +
        (sim.duration_s && sim.t_s >= sim.duration_s ? " (done: resting still)" :
          sim.duration_s ? ` of ${S.fmt(sim.duration_s, 0)} s` : "");
    }
    $("btn-save").disabled = !st.device;
    $("btn-load").disabled = !st.device || !st.saved_offsets;
  }
  async function poll() {
    try { render(await S.api("GET", "/api/v1/wizards/imu")); }
    catch (e) { $("action-msg").textContent = "wizard: " + e.message; }
  }
  async function act(path, done) {
    try {
      const r = await S.api("POST", "/api/v1/wizards/imu/" + path);
      $("action-msg").textContent = done(r);
      $("action-msg").className = "ok";
    } catch (e) { $("action-msg").textContent = e.message; $("action-msg").className = "bad"; }
    poll();
  }
  async function main() {
    await S.init();
    $("btn-start").onclick = () => act("start", () => "Started over.");
    $("btn-straighten").onclick = () => act("straighten", () => "Display zeroed at the current attitude.");
    $("btn-save").onclick = () => act("save", (r) => `Saved ${r.offsets.length} offsets (levels sys ${r.levels.sys}, ` +
      `gyro ${r.levels.gyro}, accel ${r.levels.accel}, mag ${r.levels.mag}) at ${r.saved_at}.`);
    $("btn-load").onclick = () => act("load", (r) => `Loaded the offsets saved at ${r.saved_at} into the sensor.`);
    for (const b of document.querySelectorAll("#sim-panel button")) {
      b.onclick = async () => {
        try { await S.api("POST", "/api/v1/wizards/imu/sim/motion", { motion: b.dataset.motion }); }
        catch (e) { $("action-msg").textContent = e.message; $("action-msg").className = "bad"; }
        poll();
      };
    }
    poll();
    setInterval(poll, 300);
  }
  main();
})();
