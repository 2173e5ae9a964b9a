// Top-down 2D plot (world x right, y up) of the tag map and the trajectories, for small screens.
// The view frames the tag map and the bulk of the tracks (a few outliers, e.g. a divergence spike, are left
// outside it rather than shrinking the tag field into a corner), moves smoothly, and carries a metric scale
// bar; the tracks are kept in sessionStorage so a reload keeps the trail.
"use strict";
class TopDownPlot {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.tags = [];
    this.tracks = { fused: [], tag: [], truth: [] };
    this.colors = { fused: "#1e6eff", tag: "#ff8c00", truth: "#28b43c" };
    this.cam = null;
    this.showTruth = true;
    this.maxPoints = 1500;
    this.view = null;  // [x0, x1, y0, y1] shown, eased towards bounds()
    this.storeKey = "seapose.plot2d.tracks";
    try {
      const saved = JSON.parse(sessionStorage.getItem(this.storeKey) || "null");
      if (saved) for (const k in this.tracks) if (Array.isArray(saved[k])) this.tracks[k] = saved[k];
    } catch (e) { /* a bad entry: start afresh */ }
    setInterval(() => this.save(), 2000);
    window.addEventListener("pagehide", () => this.save());
  }
  save() {
    try { sessionStorage.setItem(this.storeKey, JSON.stringify(this.tracks)); } catch (e) { /* full: skip */ }
  }
  setTagmap(tm) {
    this.tags = (tm && tm.tags) ? tm.tags : [];
  }
  add(kind, p) {
    if (!p) return;
    const tr = this.tracks[kind];
    const last = tr[tr.length - 1];
    if (last && Math.hypot(p[0] - last[0], p[1] - last[1]) < 0.02) return;
    tr.push([p[0], p[1]]);
    if (tr.length > this.maxPoints) {  // thin the older half
      const half = tr.length >> 1;
      this.tracks[kind] = tr.slice(0, half).filter((_, i) => i % 2 === 0).concat(tr.slice(half));
    }
  }
  // The region to show: every tag, and the 2nd..98th percentile of the track points (outliers left out).
  bounds() {
    const q = (arr, f) => arr[Math.min(arr.length - 1, Math.max(0, Math.floor(f * (arr.length - 1))))];
    let xs = [], ys = [];
    for (const k in this.tracks) {
      if (k === "truth" && !this.showTruth) continue;
      for (const p of this.tracks[k]) { xs.push(p[0]); ys.push(p[1]); }
    }
    xs.sort((a, b) => a - b); ys.sort((a, b) => a - b);
    const ex = xs.length ? [q(xs, 0.02), q(xs, 0.98)] : [], ey = ys.length ? [q(ys, 0.02), q(ys, 0.98)] : [];
    for (const t of this.tags) { ex.push(t.position[0]); ey.push(t.position[1]); }
    if (!ex.length) return [-1, 1, -1, 1];
    const pad = 0.3;
    return [Math.min(...ex) - pad, Math.max(...ex) + pad, Math.min(...ey) - pad, Math.max(...ey) + pad];
  }
  // A round length (1, 2 or 5 x 10^n m) near a fifth of the width, for the scale bar.
  static scaleLength(metres) {
    const p = Math.pow(10, Math.floor(Math.log10(metres)));
    for (const m of [5, 2, 1]) if (m * p <= metres) return m * p;
    return p;
  }
  draw() {
    const c = this.canvas, g = this.ctx;
    const w = c.clientWidth || c.width, h = c.clientHeight || c.height;
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    g.clearRect(0, 0, w, h);
    const target = this.bounds();
    if (!this.view) this.view = target;
    else this.view = this.view.map((v, i) => v + 0.08 * (target[i] - v));  // ease: no jumps
    const [x0, x1, y0, y1] = this.view;
    const s = Math.min(w / (x1 - x0), h / (y1 - y0));
    const ox = (w - s * (x1 - x0)) / 2, oy = (h - s * (y1 - y0)) / 2;
    const X = (x) => ox + (x - x0) * s, Y = (y) => h - (oy + (y - y0) * s);
    g.strokeStyle = "#223"; g.lineWidth = 1;  // 1 m grid
    for (let gx = Math.ceil(x0); gx <= x1; gx++) { g.beginPath(); g.moveTo(X(gx), 0); g.lineTo(X(gx), h); g.stroke(); }
    for (let gy = Math.ceil(y0); gy <= y1; gy++) { g.beginPath(); g.moveTo(0, Y(gy)); g.lineTo(w, Y(gy)); g.stroke(); }
    g.font = "11px sans-serif"; g.textAlign = "center";
    for (const t of this.tags) {
      const half = t.size * s / 2, px = X(t.position[0]), py = Y(t.position[1]);
      g.fillStyle = "#ddd"; g.fillRect(px - half, py - half, 2 * half, 2 * half);
      g.fillStyle = "#000"; g.fillText(String(t.id), px, py + 4);
    }
    for (const k of ["truth", "tag", "fused"]) {
      if (k === "truth" && !this.showTruth) continue;
      const tr = this.tracks[k];
      if (tr.length < 2) continue;
      g.strokeStyle = this.colors[k]; g.lineWidth = k === "fused" ? 2 : 1.5; g.beginPath();
      g.moveTo(X(tr[0][0]), Y(tr[0][1]));
      for (const p of tr) g.lineTo(X(p[0]), Y(p[1]));
      g.stroke();
    }
    // the metric scale bar, bottom left
    const len = TopDownPlot.scaleLength((w / s) / 5);
    const bx = 10, by = h - 12;
    g.strokeStyle = "#e6edf3"; g.lineWidth = 2; g.beginPath();
    g.moveTo(bx, by - 4); g.lineTo(bx, by); g.lineTo(bx + len * s, by); g.lineTo(bx + len * s, by - 4); g.stroke();
    g.fillStyle = "#e6edf3"; g.textAlign = "left";
    g.fillText(len >= 1 ? `${len} m` : `${Math.round(len * 100)} cm`, bx + len * s + 6, by);
    g.textAlign = "center";
    if (this.cam) {
      g.fillStyle = "#fff"; g.beginPath(); g.arc(X(this.cam[0]), Y(this.cam[1]), 5, 0, 2 * Math.PI); g.fill();
      if (this.heading !== undefined) {
        g.strokeStyle = "#fff"; g.lineWidth = 2; g.beginPath(); g.moveTo(X(this.cam[0]), Y(this.cam[1]));
        g.lineTo(X(this.cam[0]) + 18 * Math.cos(this.heading), Y(this.cam[1]) - 18 * Math.sin(this.heading));
        g.stroke();
      }
    }
  }
}
window.TopDownPlot = TopDownPlot;
