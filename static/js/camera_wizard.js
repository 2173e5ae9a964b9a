// seapose camera-calibration wizard page: drives /api/v1/wizards/camera. No external code.
"use strict";

const CW = (() => {
  const BASE = "/api/v1/wizards/camera";
  const $ = (id) => document.getElementById(id);
  let last = null;
  let streamOn = false;
  let previewOn = false;
  let thumbIds = "";

  // Through the shared helper (common.js): the token dialog, the stored token, JSON errors.
  const api = (method, path, body) => Seapose.api(method, BASE + path, body);

  function say(text, cls) {
    const m = $("msg");
    m.textContent = text || "";
    m.className = cls || "warn";
  }

  async function act(method, path, body) {
    try {
      const st = await api(method, path, body);
      say("");
      render(st);
      return st;
    } catch (e) {
      say(e.message, "bad");
      return null;
    }
  }

  function boardFromForm() {
    const kind = $("board-kind").value;
    const b = { kind, cols: parseInt($("board-cols").value, 10), rows: parseInt($("board-rows").value, 10),
                square_m: parseFloat($("board-square").value) / 1000 };
    if (kind === "charuco") b.dictionary = $("board-dict").value;
    return b;
  }

  function bars(progress) {
    const box = $("bars");
    if (box.children.length !== progress.length * 3) {
      box.innerHTML = "";
      for (const p of progress) {
        const name = document.createElement("span"); name.textContent = p.name;
        const bar = document.createElement("div"); bar.className = "bar";
        const fill = document.createElement("div"); fill.id = "bar-" + p.name; bar.appendChild(fill);
        const pct = document.createElement("span"); pct.id = "pct-" + p.name;
        box.append(name, bar, pct);
      }
    }
    for (const p of progress) {
      const fill = $("bar-" + p.name);
      fill.style.width = Math.round(100 * p.progress) + "%";
      fill.className = p.progress >= 1 ? "full" : "";
      $("pct-" + p.name).textContent = Math.round(100 * p.progress) + "%";
    }
  }

  function coverage(cov) {
    const c = $("coverage");
    const g = c.getContext("2d");
    g.fillStyle = "#0b1119"; g.fillRect(0, 0, c.width, c.height);
    if (!cov) return;
    const rows = cov.counts.length, cols = cov.counts[0].length;
    const w = c.width / cols, h = c.height / rows;
    let max = 1;
    for (const r of cov.counts) for (const v of r) max = Math.max(max, v);
    for (let i = 0; i < rows; i++) {
      for (let j = 0; j < cols; j++) {
        const v = cov.counts[i][j];
        const corner = (i === 0 || i === rows - 1) && (j === 0 || j === cols - 1);
        g.fillStyle = v ? `rgba(63,185,80,${0.25 + 0.75 * v / max})` : (corner ? "#67221f" : "#30363d");
        g.fillRect(j * w + 1, i * h + 1, w - 2, h - 2);
      }
    }
    g.fillStyle = "#e6edf3"; g.font = "12px system-ui";
    g.fillText(Math.round(100 * cov.fraction) + "% of cells", 6, c.height - 6);
  }

  function fmt(v, d) { return (v === null || v === undefined) ? "–" : Number(v).toFixed(d); }

  function result(res) {
    const panel = $("result-panel");
    if (!res) { panel.classList.add("hidden"); return; }
    panel.classList.remove("hidden");
    const K = res.K, d = res.dist, s = res.std, cur = res.current;
    const rows = [["fx", K[0][0], s.fx, cur.K[0][0], 2], ["fy", K[1][1], s.fy, cur.K[1][1], 2],
                  ["cx", K[0][2], s.cx, cur.K[0][2], 2], ["cy", K[1][2], s.cy, cur.K[1][2], 2],
                  ["k1", d[0], s.k1, cur.dist[0], 4], ["k2", d[1], s.k2, cur.dist[1], 4],
                  ["p1", d[2], s.p1, cur.dist[2], 5], ["p2", d[3], s.p2, cur.dist[3], 5],
                  ["k3", d[4], s.k3, cur.dist[4], 4]];
    const t = $("result-table");
    while (t.rows.length > 1) t.deleteRow(1);
    for (const [n, v, sd, c, dig] of rows) {
      const r = t.insertRow();
      r.insertCell().textContent = n; r.insertCell().textContent = fmt(v, dig);
      r.insertCell().textContent = "± " + fmt(sd, dig); r.insertCell().textContent = fmt(c, dig);
    }
    $("rms").textContent = `RMS reprojection error ${fmt(res.rms_px, 3)} px over ${res.n_views} views` +
      (cur.rms_px !== null && cur.rms_px !== undefined ? ` (current calibration: ${fmt(cur.rms_px, 3)} px)` : "");
    const h = res.held_out;
    $("held-out").textContent = h ? `Held-out check: calibrated on ${h.n_train} views (RMS ${fmt(h.train_rms_px, 3)} px),`
      + ` ${h.n_test} unseen views reproject with RMS ${fmt(h.test_rms_px, 3)} px.` : "Held-out check needs 8 views or more.";
    const body = $("views-table").tBodies[0];
    body.innerHTML = "";
    const outliers = new Set(res.outlier_sample_ids);
    for (const v of res.views) {
      const r = body.insertRow();
      if (outliers.has(v.sample_id)) r.className = "outlier";
      r.insertCell().textContent = v.name + (outliers.has(v.sample_id) ? " (outlier)" : "");
      r.insertCell().textContent = fmt(v.rms_px, 3);
      const b = document.createElement("button");
      b.textContent = "Drop"; b.className = "drop"; b.dataset.sample = v.sample_id;
      b.onclick = () => act("POST", "/drop", { sample_ids: [v.sample_id] });
      r.insertCell().appendChild(b);
    }
    $("drop-outliers-btn").disabled = outliers.size === 0;
  }

  function thumbs(samples) {
    const ids = samples.map((s) => s.id).join(",");
    if (ids === thumbIds) return;
    thumbIds = ids;
    const box = $("thumbs");
    box.innerHTML = "";
    for (const s of samples) {
      const img = document.createElement("img");
      img.src = `${BASE}/samples/${s.id}.jpg`;
      img.title = `sample ${s.id}: X ${s.params.X.toFixed(2)} Y ${s.params.Y.toFixed(2)} ` +
        `size ${s.params.size.toFixed(2)} skew ${s.params.skew.toFixed(2)}`;
      box.appendChild(img);
    }
  }

  function streams(state) {
    const wantStream = state === "collecting";
    if (wantStream !== streamOn) {
      $("video").src = wantStream ? `${BASE}/stream.mjpg` : (state === "idle" ? "" : `${BASE}/frame.jpg?t=${Date.now()}`);
      streamOn = wantStream;
    }
    const wantPreview = state === "result";
    if (wantPreview !== previewOn) {
      $("undistorted").src = wantPreview ? `${BASE}/undistorted.mjpg` : "";
      previewOn = wantPreview;
    }
  }

  // The simulated rig's board: a pad of places, tilts and distances (shown only in simulation).
  const simPose = { place: "centre", tilt: "flat", distance: "mid" };
  let simBuilt = false;
  let simQueue = Promise.resolve();  // moves go one after the other: the last press is where the board ends

  function simButtons(boxId, key, names) {
    const box = $(boxId);
    box.innerHTML = "";
    for (const n of names) {
      const b = document.createElement("button");
      b.textContent = n; b.dataset.sim = key; b.dataset.value = n;
      b.id = `sim-${key}-${n}`;
      b.onclick = () => {
        const before = simPose[key];
        simPose[key] = n;
        const pose = Object.assign({}, simPose);
        simQueue = simQueue.then(async () => {
          if (!(await act("POST", "/sim/move", pose)) && simPose[key] === n) simPose[key] = before;
        });
      };
      box.appendChild(b);
    }
  }

  function simPanel(st) {
    const sb = st.simulated_board;
    $("sim-panel").classList.toggle("hidden", !sb);
    if (!sb) return;
    if (!simBuilt) {
      simButtons("sim-places", "place", sb.places);
      simButtons("sim-tilts", "tilt", sb.tilts);
      simButtons("sim-distances", "distance", sb.distances);
      simBuilt = true;
    }
    const collecting = st.state === "collecting" && sb.active;
    for (const b of document.querySelectorAll("#sim-panel button")) {
      b.disabled = !collecting;
      b.classList.toggle("on", simPose[b.dataset.sim] === b.dataset.value);
    }
    $("sim-pose").textContent = !sb.active ? "Press Start to show the board." :
      `Now: ${sb.pose}${sb.moving ? " (moving)" : " (still)"}.`;
  }

  function render(st) {
    if (!st) return;
    last = st;
    const pill = $("state");
    pill.textContent = st.state + (st.good_enough && st.state === "collecting" ? " · good enough" : "");
    pill.className = "pill " + ({ collecting: "warn", result: "ok", accepted: "ok", cancelled: "" }[st.state] || "");
    bars(st.progress);
    coverage(st.coverage);
    $("n-samples").textContent = st.n_samples;
    $("n-frames").textContent = st.frames_seen;
    const g = $("guidance");
    g.innerHTML = "";
    const tips = st.state === "idle" ? ["Choose the board and press Start."] :
      st.state === "accepted" ? [`Saved${st.saved && st.saved.path ? " to " + st.saved.path : ""}: the new ` +
                                 "intrinsics are in force."] :
      st.state === "cancelled" ? ["Cancelled: the calibration was left as it was."] :
      st.state === "result" ? ["Check the result: drop views with large errors (outliers are red), watch the " +
                               "undistorted preview (straight edges must look straight), then Accept or Cancel."] :
      st.guidance;
    for (const t of tips) { const li = document.createElement("li"); li.textContent = t; g.appendChild(li); }
    const v = $("verdict");
    if (st.last && st.state === "collecting") {
      v.textContent = st.last.reason;
      v.className = st.last.accepted ? "kept" : "rejected";
    } else { v.textContent = "–"; v.className = "muted"; }
    const collecting = st.state === "collecting";
    $("calibrate-btn").disabled = !(collecting && st.good_enough);
    $("force-btn").disabled = !(collecting && st.n_samples >= 4);
    $("accept-btn").disabled = st.state !== "result";
    thumbs(st.samples);
    simPanel(st);
    result(st.state === "result" ? st.result : null);
    if (st.error) say(st.error, "bad");
    streams(st.state);
  }

  async function poll() {
    try {
      render(await api("GET", ""));
    } catch (e) {
      say("cannot reach the server: " + e.message, "bad");
    }
    setTimeout(poll, 500);
  }

  function init() {
    Seapose.init();
    $("board-kind").onchange = () => $("dict-label").classList.toggle("hidden", $("board-kind").value !== "charuco");
    $("start-btn").onclick = () => {
      Object.assign(simPose, { place: "centre", tilt: "flat", distance: "mid" });
      return act("POST", "/start", { board: boardFromForm() });
    };
    $("calibrate-btn").onclick = async () => { say("calibrating…", "muted"); await act("POST", "/calibrate", {}); };
    $("force-btn").onclick = async () => { say("calibrating…", "muted"); await act("POST", "/calibrate", { force: true }); };
    $("drop-outliers-btn").onclick = () => {
      if (last && last.result && last.result.outlier_sample_ids.length) {
        act("POST", "/drop", { sample_ids: last.result.outlier_sample_ids });
      }
    };
    $("more-btn").onclick = () => act("POST", "/resume");
    $("accept-btn").onclick = () => act("POST", "/accept");
    $("cancel-btn").onclick = () => act("POST", "/cancel");
    $("cancel2-btn").onclick = () => act("POST", "/cancel");
    poll();
  }

  return { init, render, api };
})();

document.addEventListener("DOMContentLoaded", CW.init);
