// seapose: shared helpers of every page (token, API calls, auth banner). No external code.
"use strict";
const TOKEN_KEY = "seapose.token";
// The site's pages, in the order of every page's top bar (one list, filled into <nav data-site-nav>).
const SITE_NAV = [
  ["/", "Dashboard"],
  ["/static/imu_wizard.html", "IMU wizard"],
  ["/static/camera_wizard.html", "Camera wizard"],
  ["/static/calibration.html", "Calibration"],
  ["/static/recordings.html", "Recordings"],
  ["/static/survey.html", "Survey"],
  ["/docs", "API"],
];
const TOKEN_DIALOG = `<form method="dialog">
    <p>API token <span id="token-why" class="muted"></span></p>
    <input id="token-input" type="password" size="40" autocomplete="off" placeholder="paste token">
    <p id="token-msg" class="bad"></p>
    <button value="ok" class="primary">OK</button> <button value="cancel" formnovalidate>Cancel</button>
  </form>`;

const Seapose = {
  info: null,
  token() {
    return localStorage.getItem(TOKEN_KEY) || "";
  },
  setToken(t) {
    if (t) localStorage.setItem(TOKEN_KEY, t); else localStorage.removeItem(TOKEN_KEY);
  },
  // A token in the URL (#token=...) as printed in the server log: keep it and clean the address bar.
  takeTokenFromHash() {
    const m = /(?:^#|&)token=([^&]+)/.exec(location.hash);
    if (m) {
      this.setToken(decodeURIComponent(m[1]));
      history.replaceState(null, "", location.pathname + location.search);
    }
  },
  async api(method, url, body, isForm) {
    const headers = {};
    const tok = this.token();
    if (tok) headers["Authorization"] = "Bearer " + tok;
    const opts = { method, headers };
    if (body !== undefined && body !== null) {
      if (isForm) opts.body = body;
      else { headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(body); }
    }
    let resp = await fetch(url, opts);
    if (resp.status === 401 && this.info && this.info.auth) {
      if (await this.askToken("This action needs the API token.")) return this.api(method, url, body, isForm);
    }
    let data = null;
    const ct = resp.headers.get("Content-Type") || "";
    if (ct.includes("application/json")) data = await resp.json();
    if (!resp.ok) {
      const msg = (data && data.error) ? data.error : resp.status + " " + resp.statusText;
      const err = new Error(msg); err.status = resp.status; throw err;
    }
    return data;
  },
  // Ask for the token once (a dialog), check it against the server, keep it in localStorage.
  fillNav() {
    for (const nav of document.querySelectorAll("nav[data-site-nav]")) {
      for (const [href, label] of SITE_NAV) {
        const a = document.createElement("a");
        a.href = href; a.textContent = label;
        if (href === location.pathname) a.setAttribute("aria-current", "page");
        nav.appendChild(a);
      }
    }
  },
  tokenDialog() {
    let dlg = document.getElementById("token-dialog");
    if (!dlg) {
      dlg = document.createElement("dialog");
      dlg.id = "token-dialog";
      dlg.innerHTML = TOKEN_DIALOG;
      document.body.appendChild(dlg);
    }
    return dlg;
  },
  askToken(why) {
    return new Promise((resolve) => {
      const dlg = this.tokenDialog();
      document.getElementById("token-why").textContent = why || "";
      const input = document.getElementById("token-input");
      const msg = document.getElementById("token-msg");
      input.value = ""; msg.textContent = "";
      dlg.showModal();
      const form = dlg.querySelector("form");
      form.onsubmit = async (ev) => {
        ev.preventDefault();
        if (ev.submitter && ev.submitter.value === "cancel") { dlg.close(); resolve(false); return; }
        const t = input.value.trim();
        const r = await fetch("/api/v1/auth/check", { method: "POST", headers: { Authorization: "Bearer " + t } });
        if (r.ok) { this.setToken(t); dlg.close(); this.showAuth(); resolve(true); }
        else msg.textContent = "Wrong token (see the server's log or its config dir, file api_token).";
      };
    });
  },
  showAuth() {
    const banner = document.getElementById("noauth-banner");
    if (banner && this.info) banner.classList.toggle("hidden", this.info.auth);
    const tb = document.getElementById("token-btn");
    if (tb && this.info) {
      tb.classList.toggle("hidden", !this.info.auth);
      tb.textContent = this.token() ? "Token set" : "Enter token";
    }
  },
  async init() {
    this.takeTokenFromHash();
    try { this.info = await (await fetch("/api/v1/info")).json(); } catch (e) { this.info = { auth: true }; }
    this.showAuth();
    const tb = document.getElementById("token-btn");
    if (tb) tb.onclick = () => this.askToken("Paste the API token from the server's log.");
    return this.info;
  },
  // The estimator's state for the pill: DESIGN.md's names (initializing, tracking, coasting, lost,
  // vision_only), and the names older servers report (uninitialized, dead_reckoning) mapped onto them.
  filterState(st) {
    if (!st) return { label: "connecting…", cls: "warn", state: null };
    if (st.state === "error") return { label: "source error", cls: "bad", state: "error" };
    if (st.state === "ended") return { label: "source ended", cls: "warn", state: "ended" };
    const f = st.filter;
    let s = f && f.state;
    if (!f) s = (st.rates && st.rates.imu_hz === 0 && st.rates.frames_hz > 0) ? "vision_only" : "initializing";
    s = { uninitialized: "initializing", not_initialized: "initializing", dead_reckoning: "coasting" }[s] || s;
    const since = f && f.seconds_since_tag !== undefined && f.seconds_since_tag !== null ? f.seconds_since_tag
      : st.last_tag_s_ago;
    const table = {
      initializing: ["initializing", "warn"], tracking: ["tracking", "ok"], lost: ["lost", "bad"],
      vision_only: ["vision only", "vision"],
      coasting: ["coasting" + (since !== null && since !== undefined ? ` ${Number(since).toFixed(0)} s since a tag` : ""),
                 "warn"],
    };
    const [label, cls] = table[s] || [String(s || "?"), "warn"];
    return { label, cls, state: s };
  },
  fmt(v, digits) {
    return (v === null || v === undefined || Number.isNaN(v)) ? "–" : Number(v).toFixed(digits);
  },
  deg(rad) { return rad * 180 / Math.PI; },
  // roll, pitch, yaw (deg) of q = [w, x, y, z] (ZYX, as core.geometry.rotmat_to_rpy).
  quatToRpyDeg(q) {
    const [w, x, y, z] = q;
    const roll = Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y));
    const pitch = Math.asin(Math.max(-1, Math.min(1, 2 * (w * y - z * x))));
    const yaw = Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
    return [roll, pitch, yaw].map((a) => a * 180 / Math.PI);
  },
  setLevels(container, levels) {
    for (const k of ["sys", "gyro", "accel", "mag"]) {
      const v = levels ? levels[k] : 0;
      const bar = container.querySelector(`[data-level="${k}"]`);
      const num = container.querySelector(`[data-level-num="${k}"]`);
      if (bar) { bar.style.width = (v / 3 * 100) + "%"; bar.className = "l" + v; }
      if (num) num.textContent = v;
    }
  },
};
window.Seapose = Seapose;
Seapose.fillNav();
