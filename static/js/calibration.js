// Calibration page: what is in force, history with restore, upload/download, and the tag map editor.
"use strict";
// The 22 offset bytes (0x55..0x6A, int16 little-endian) in the units the chip runs in (datasheet 3.6.4:
// accelerometer 1 m/s^2 = 100 LSB, magnetometer 1 uT = 16 LSB, gyroscope 1 deg/s = 16 LSB; radii raw).
function offsetsText(b) {
  const v = [];
  for (let i = 0; i + 1 < b.length; i += 2) { const u = b[i] | (b[i + 1] << 8); v.push(u >= 32768 ? u - 65536 : u); }
  const f = (xs, k, d) => xs.map((x) => (x / k).toFixed(d)).join(", ");
  return `accel ${f(v.slice(0, 3), 100, 2)} m/s² · mag ${f(v.slice(3, 6), 16, 1)} µT · ` +
    `gyro ${f(v.slice(6, 9), 16, 2)} °/s · radius accel ${v[9]}, mag ${v[10]}`;
}
(function () {
  const $ = (id) => document.getElementById(id);
  const S = window.Seapose;
  const num = (a, d) => a.map((v) => Number(v).toFixed(d)).join(", ");
  const say = (id, text, ok) => { $(id).textContent = text; $(id).className = ok ? "ok" : "bad"; };

  async function loadCalibration() {
    const v = await S.api("GET", "/api/v1/calibration");
    const c = v.calibration;
    $("refused").classList.toggle("hidden", v.ok);
    $("refused").textContent = v.ok ? "" : v.error;
    $("saved-at").textContent = c.saved_at ? "saved " + c.saved_at : "(defaults, never saved)";
    $("imu-offsets").textContent = c.imu.bno055_offsets ? offsetsText(c.imu.bno055_offsets) : "none saved";
    $("imu-offsets").title = c.imu.bno055_offsets ? "raw bytes: " + c.imu.bno055_offsets.join(" ") : "";
    const lv = c.imu.levels;
    $("imu-levels").textContent = `sys ${lv.sys} gyro ${lv.gyro} accel ${lv.accel} mag ${lv.mag}`;
    $("imu-axis").textContent = `0x${c.imu.axis_map.config.toString(16)} / 0x${c.imu.axis_map.sign.toString(16)}`;
    const K = c.camera.K;
    $("cam-size").textContent = c.camera.image_size.join(" x ");
    $("cam-f").textContent = num([K[0][0], K[1][1]], 2);
    $("cam-c").textContent = num([K[0][2], K[1][2]], 2);
    $("cam-dist").textContent = num(c.camera.dist, 4);
    $("cam-rms").textContent = c.camera.rms_px === null ? "n/a" : Number(c.camera.rms_px).toFixed(3);
    $("cam-flip").textContent = c.camera.flip;
    $("ext-t").textContent = num(c.extrinsics.T_imu_cam.position, 3);
    $("ext-q").textContent = num(c.extrinsics.T_imu_cam.orientation_wxyz, 4);
    $("ext-dt").textContent = Number(c.extrinsics.time_offset_s || 0).toFixed(4);
    $("cal-path").textContent = v.persistent ? v.path : "in memory only";
    const h = await S.api("GET", "/api/v1/calibration/history");
    const t = $("history");
    t.innerHTML = "<tr><th>replaced at</th><th>summary</th><th></th></tr>";
    for (const e of h.entries) {
      const tr = document.createElement("tr");
      tr.innerHTML = "<td></td><td style='text-align:left'></td><td></td>";
      tr.children[0].textContent = e.archived_at;
      tr.children[1].textContent = e.summary;
      if (e.valid) {
        const b = document.createElement("button");
        b.textContent = "Restore";
        b.onclick = async () => {
          try { await S.api("POST", `/api/v1/calibration/history/${encodeURIComponent(e.id)}/restore`); say("cal-msg", "Restored " + e.id, true); }
          catch (err) { say("cal-msg", err.message, false); }
          loadCalibration();
        };
        tr.children[2].appendChild(b);
      }
      t.appendChild(tr);
    }
    if (!h.entries.length) t.innerHTML += "<tr><td colspan=3 class='muted'>no previous versions</td></tr>";
  }

  function tagRow(tag) {
    const tr = document.createElement("tr");
    tr.dataset.id = tag.id;
    const inp = (v, w) => `<input value="${v}" size="${w}">`;
    tr.innerHTML = `<td>${tag.id}</td><td>${inp(tag.size, 6)}</td><td>${inp(tag.position.join(", "), 18)}</td>` +
                   `<td>${inp(tag.orientation_wxyz.map((v) => Number(v).toFixed(5)).join(", "), 34)}</td><td></td>`;
    const save = document.createElement("button"); save.textContent = "Save";
    const del = document.createElement("button"); del.textContent = "Delete";
    const [sizeI, posI, qI] = tr.querySelectorAll("input");
    const parse = (s) => s.split(",").map((x) => Number(x.trim()));
    save.onclick = async () => {
      try {
        await S.api("PATCH", `/api/v1/tagmap/tags/${tag.id}`,
          { size: Number(sizeI.value), position: parse(posI.value), orientation_wxyz: parse(qI.value) });
        say("tm-msg", `Tag ${tag.id} saved.`, true);
      } catch (e) { say("tm-msg", e.message, false); }
      loadTagmap();
    };
    del.onclick = async () => {
      if (!confirm(`Remove tag ${tag.id}?`)) return;
      try { await S.api("DELETE", `/api/v1/tagmap/tags/${tag.id}`); say("tm-msg", `Tag ${tag.id} removed.`, true); }
      catch (e) { say("tm-msg", e.message, false); }
      loadTagmap();
    };
    tr.lastChild.append(save, " ", del);
    return tr;
  }
  let tagmapView = null;  // the last GET /api/v1/tagmap: the map, its family and every family
  function showFamilies(v) {
    const sel = $("tm-family");
    if (!sel.options.length) {
      for (const f of v.families) {
        const o = document.createElement("option");
        o.value = f.family; o.textContent = `${f.family} (ids ${f.ids[0]}..${f.ids[1]})`;
        sel.appendChild(o);
      }
    }
    sel.value = v.family.family;
  }
  async function loadTagmap() {
    const v = await S.api("GET", "/api/v1/tagmap");
    tagmapView = v;
    showFamilies(v);
    $("tm-persist").textContent = v.persistent ? v.path : "(in memory: the simulator draws its own world)";
    const t = $("tags");
    t.innerHTML = "<tr><th>id</th><th>size (m)</th><th>position x, y, z (m)</th><th>orientation w, x, y, z</th><th></th></tr>";
    for (const tag of v.tagmap.tags) t.appendChild(tagRow(tag));
    $("tm-download").href = "data:application/json," + encodeURIComponent(JSON.stringify(v.tagmap, null, 2));
  }
  async function upload(fileInput, url, msgId, after) {
    const f = fileInput.files[0];
    if (!f) return;
    const fd = new FormData(); fd.append("file", f);
    try { await S.api("PUT", url, fd, true); say(msgId, `Uploaded ${f.name}.`, true); }
    catch (e) { say(msgId, `${f.name} refused: ${e.message}`, false); }
    fileInput.value = "";
    after();
  }
  async function main() {
    await S.init();
    $("upload-btn").onclick = () => $("upload").click();
    $("upload").onchange = () => upload($("upload"), "/api/v1/calibration", "cal-msg", loadCalibration);
    $("tm-upload-btn").onclick = () => $("tm-upload").click();
    $("tm-upload").onchange = () => upload($("tm-upload"), "/api/v1/tagmap", "tm-msg", loadTagmap);
    $("tm-family").onchange = async () => {
      // the whole map in the new family: the server refuses it (and names the tag) if an id is out of range
      const doc = Object.assign({}, tagmapView.tagmap, { family: $("tm-family").value });
      try { await S.api("PUT", "/api/v1/tagmap", doc); say("tm-msg", `Tag map family set to ${doc.family}.`, true); }
      catch (e) { say("tm-msg", e.message, false); }
      loadTagmap();
    };
    $("add-tag").onclick = async () => {
      // the id range is the server's (core/tag_families.py): none is guessed here before the map loads
      if (!tagmapView) { say("tm-msg", "The tag map has not loaded yet.", false); return; }
      const ids = tagmapView.family.ids, name = tagmapView.family.family;
      const id = prompt(`New ${name} tag id (${ids[0]}..${ids[1]}):`);
      if (id === null) return;
      try {
        await S.api("POST", "/api/v1/tagmap/tags", { id: Number(id), size: 0.1, position: [0, 0, 0], orientation_wxyz: [1, 0, 0, 0] });
        say("tm-msg", `Tag ${id} added; set its size and pose.`, true);
      } catch (e) { say("tm-msg", e.message, false); }
      loadTagmap();
    };
    loadCalibration().catch((e) => say("cal-msg", e.message, false));
    loadTagmap().catch((e) => say("tm-msg", e.message, false));
  }
  main();
})();
