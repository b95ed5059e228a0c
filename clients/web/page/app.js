// The contour-web page: a live view of the cell from contour-web's WebSocket (/ws, subprotocol
// contour-web.v1), the stored contours, and the operator's controls. Plain JavaScript, no build
// step. Messages follow protobuf's JSON mapping: fields at their default value may be absent,
// 64-bit integers arrive as strings, enums as their names.
"use strict";

(function () {
  // ---------------------------------------------------------------------------------------
  // Helpers

  const $ = (id) => document.getElementById(id);
  // A number from a JSON field that may be absent (proto3 default), a string (64-bit, NaN).
  const num = (v, dflt = 0) => (v === undefined || v === null || v === "" ? dflt : Number(v));
  const fmt = (v, digits = 1) => (Number.isFinite(v) ? v.toFixed(digits) : "–");
  // "PHASE_TRACE" -> "trace"; numbers stay as they are.
  const enumName = (v, prefix) => {
    if (v === undefined || v === null) return "";
    const s = String(v);
    return s.startsWith(prefix) ? s.slice(prefix.length).toLowerCase() : s.toLowerCase();
  };
  const el = (tag, attrs = {}, ...children) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (k === "class") e.className = v;
      else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v);
    }
    for (const c of children) e.append(c);
    return e;
  };
  const meta = (name) => {
    const m = document.querySelector(`meta[name="${name}"]`);
    const v = m ? m.getAttribute("content") : "";
    // An unfilled placeholder ("{{ROLE}}") means the page was not served by contour-web.
    return v && !v.includes("{{") ? v : "";
  };

  const kHistoryS = 10;      // the plot's time window, s of tracker time
  const kForcePxPerN = 10;   // force arrow length on screen
  const kDefaultTipRadiusMm = 2;

  // ---------------------------------------------------------------------------------------
  // State (window.contourWeb: the browser tests read it back)

  const S = {
    role: meta("contour-role"),
    csrf: meta("contour-csrf"),
    version: "",
    ws: null,
    wsOpen: false,
    wsDrops: 0,
    daemon: { connected: null, address: "", message: "" },
    config: null,
    tipRadiusMm: kDefaultTipRadiusMm,
    status: null,
    statusCount: 0,
    live: { id: null, points: [] },   // the contour being recorded (or the last one)
    contours: [],
    total: 0,
    history: [],                       // {t, f, v}: |F| in N, tangential speed in mm/s
    lastTip: null,
    speedMmS: 0,
    drawn: { compensated: 0, raw: 0, searchLines: 0 },
    nextId: 1,
    pending: new Map(),
    replies: [],
    events: [],
    contourView: null,                 // {id, info, points, comparison}
  };
  window.contourWeb = S;

  // ---------------------------------------------------------------------------------------
  // Log of replies and events

  function log(text, kind = "info") {
    const li = el("li", { class: kind, text: `${new Date().toLocaleTimeString()}  ${text}` });
    const ol = $("log");
    ol.prepend(li);
    while (ol.children.length > 60) ol.lastChild.remove();
  }

  // ---------------------------------------------------------------------------------------
  // WebSocket

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/ws`, "contour-web.v1");
    S.ws = ws;
    ws.onopen = () => {
      S.wsOpen = true;
      S.everOpen = true;
      $("ws-state").textContent = "live";
      $("ws-state").className = "pill ok";
      if (S.wsDrops > 0) {
        showBanner("ws-banner", "Reconnected to contour-web.");
        setTimeout(() => { if (S.wsOpen) hideBanner("ws-banner"); }, 3000);
      } else {
        hideBanner("ws-banner");
      }
      requestContourView();
    };
    ws.onmessage = (e) => {
      let m;
      try {
        m = JSON.parse(e.data);
      } catch (err) {
        log(`contour-web sent a frame that is not JSON: ${String(e.data).slice(0, 80)}`, "error");
        return;
      }
      handle(m);
    };
    ws.onclose = (e) => {
      if (S.wsOpen) S.wsAttempts = 0;
      S.wsAttempts = (S.wsAttempts || 0) + 1;
      S.wsOpen = false;
      S.ws = null;
      S.wsDrops += 1;
      for (const [id, p] of S.pending) log(`${p.action}: no reply (connection lost)`, "error");
      S.pending.clear();
      $("ws-state").textContent = "reconnecting…";
      $("ws-state").className = "pill bad";
      const why = e.code === 1000 || !e.code ? "" : ` (code ${e.code}${e.reason ? ": " + e.reason : ""})`;
      showBanner("ws-banner", (S.everOpen ? "Lost the connection to contour-web" : "Cannot reach contour-web") +
        `${why}. Reconnecting every second (attempt ${S.wsAttempts}); the view shows the last state it had.`);
      document.body.classList.add("stale");
      setTimeout(connect, 1000);
    };
  }

  function send(msg) {
    if (!S.ws || !S.wsOpen) return false;
    S.ws.send(JSON.stringify(msg));
    return true;
  }

  // Sends an action; the reply is logged and resolves the promise (tests await it).
  function action(name, args = {}) {
    const id = S.nextId++;
    return new Promise((resolve) => {
      if (!send({ type: "action", id, csrf: S.csrf, action: name, args })) {
        log(`${name}: not sent, no connection to contour-web`, "error");
        resolve({ type: "reply", id, ok: false, code: "NOT_CONNECTED", message: "no connection" });
        return;
      }
      S.pending.set(id, { action: name, resolve });
    });
  }
  S.action = action;

  // The pinned header grows with its banners: a control scrolled into view stays below them
  // (else a click on it lands on a banner).
  if (window.ResizeObserver) {
    const sticky = document.getElementById("sticky");
    new ResizeObserver(() => {
      document.documentElement.style.scrollPaddingTop = `${sticky.offsetHeight + 8}px`;
    }).observe(sticky);
  }

  function handle(m) {
    switch (m.type) {
      case "hello":
        S.version = m.version || "";
        if (!S.role) S.role = m.role || "";
        renderRole();
        $("foot").textContent = `contour-web ${S.version}`;
        break;
      case "daemon": onDaemon(m); break;
      case "config": onConfig(m.config || {}); break;
      case "status": onStatus(m.status || {}); break;
      case "event": onEvent(m.event || {}); break;
      case "points": onPoints(m); break;
      case "contours":
        S.contours = m.contours || [];
        S.total = num(m.total, S.contours.length);
        renderContours();
        break;
      case "reply": onReply(m); break;
      case "contour": onContour(m); break;
      default:
        log(`unknown message type '${m.type}' from contour-web`, "error");
    }
  }

  function onDaemon(m) {
    S.daemon = { connected: !!m.connected, address: m.address || "", message: m.message || "" };
    const ds = $("daemon-state");
    if (S.daemon.connected) {
      ds.textContent = `daemon: ${S.daemon.address || "connected"}`;
      ds.className = "pill ok";
      hideBanner("daemon-banner");
      document.body.classList.remove("stale");
    } else {
      ds.textContent = "daemon: not there";
      ds.className = "pill bad";
      showBanner("daemon-banner",
        `contourd is not there${S.daemon.address ? " at " + S.daemon.address : ""}` +
        `${S.daemon.message ? ": " + S.daemon.message : ""}. contour-web tries again every second; ` +
        "the view shows the last state it had.");
      document.body.classList.add("stale");
    }
  }

  function onConfig(c) {
    S.config = c;
    const m = /^\s*tip_radius_m\s*=\s*([0-9.eE+-]+)/m.exec(c.toml || "");
    S.tipRadiusMm = m ? Number(m[1]) * 1000 : kDefaultTipRadiusMm;
    redrawAll();
  }

  function onStatus(st) {
        S.status = st;
    S.statusCount += 1;
    if (S.wsOpen && S.daemon.connected !== false) document.body.classList.remove("stale");
    const id = num(st.contour_id) ? String(st.contour_id) : null;
    if (id && S.live.id !== id && num(st.point_count) === 0) S.live = { id, points: [] };
    trackHistory(st);
    if (!S.role && st.role) { S.role = st.role; renderRole(); }
    renderStatus(st);
    // The contour being recorded: its list entry follows the status, not the last list.
    const c = id && S.contours.find((c) => String(c.id) === id && c.in_progress);
    const summary = c && document.querySelector(`li.contour[data-id="${id}"] .summary`);
    if (summary) {
      summary.textContent = contourSummary(Object.assign({}, c, {
        point_count: st.point_count, perimeter_mm: st.path_length_mm, closed: st.closed,
      }));
    }
    table.dirty = true;
    plotsDirty = true;
  }

  function onEvent(ev) {
    S.events.push(ev);
    if (S.events.length > 200) S.events.shift();
    const phase = enumName(ev.phase, "PHASE_");
    const fault = enumName(ev.fault, "FAULT_");
    log(`${phase}${fault && fault !== "none" ? " (" + fault + ")" : ""}${ev.message ? ": " + ev.message : ""}`,
      fault && fault !== "none" ? "error" : "event");
  }

  function onPoints(m) {
    const id = String(m.contour_id);
    const offset = num(m.offset);
    if (S.live.id !== id) S.live = { id, points: [] };
    const pts = S.live.points;
    if (offset < pts.length) pts.length = offset;  // a resend from there (a reconnect)
    if (offset > pts.length) log(`points of contour ${id}: ${offset - pts.length} missing before ${offset}`, "error");
    for (const p of m.points || []) pts.push(point(p));
    table.dirty = true;
  }

  function point(p) {
    return {
      seq: num(p.seq), t: num(p.t_s),
      x: num(p.x_mm), y: num(p.y_mm), rx: num(p.raw_x_mm), ry: num(p.raw_y_mm),
      fx: num(p.fx_n), fy: num(p.fy_n),
    };
  }

  function onReply(m) {
    S.replies.push(m);
    if (S.replies.length > 100) S.replies.shift();
    const cv = S.contourView;
    if (cv && cv.requestId === num(m.id) && !m.ok) {
      cv.loading = false;
      cv.error = `${m.code}: ${m.message}`;
      $("cv-compare").replaceChildren(el("p", { class: "bad", text: `Cannot show contour #${cv.id}: ${cv.error}` }));
      contourCanvas.dirty = true;
    }
    const p = S.pending.get(num(m.id));
    const name = p ? p.action : cv && cv.requestId === num(m.id) ? `contour #${cv.id}` : `request ${m.id}`;
    if (m.ok) log(`${name}: ok${m.message ? " — " + m.message : ""}`, "ok");
    else log(`${name} refused: ${m.code || "error"}${m.message ? " — " + m.message : ""}`, "error");
    if (p) {
      S.pending.delete(num(m.id));
      p.resolve(m);
    }
  }

  // ---------------------------------------------------------------------------------------
  // Banners, status panel

  function showBanner(id, text) {
    const b = $(id);
    b.textContent = text;
    b.hidden = false;
  }
  function hideBanner(id) { $(id).hidden = true; }

  function renderRole() {
    const r = $("role-state");
    r.textContent = `role: ${S.role || "none"}`;
    r.className = "pill " + (S.role === "operator" ? "ok" : "");
    $("controls").hidden = S.role !== "operator";
  }

  function field(dl, name, value, cls) {
    dl.append(el("dt", { text: name }), el("dd", cls ? { class: cls, text: value } : { text: value }));
  }

  function renderStatus(st) {
    const dl = $("status-fields");
    dl.replaceChildren();
    const loop = st.loop || {};
    const fault = enumName(st.fault, "FAULT_");
    field(dl, "activity", enumName(st.activity, "ACTIVITY_") || "–");
    field(dl, "phase", st.phase_name || enumName(st.phase, "PHASE_") || "–");
    field(dl, "mode", enumName(st.mode, "TRACE_MODE_") || "–");
    field(dl, "backend", st.backend || "–");
    field(dl, "contour", num(st.contour_id) ? `#${st.contour_id}` : "none");
    const pc = el("dd", { id: "point-count", text: String(num(st.point_count)) });
    dl.append(el("dt", { text: "points" }), pc);
    field(dl, "path", `${fmt(num(st.path_length_mm))} mm`);
    field(dl, "to start", `${fmt(num(st.distance_to_start_mm))} mm`);
    field(dl, "trace time", `${fmt(num(st.trace_time_s))} s`);
    field(dl, "closed", st.closed ? "yes" : "no");
    if (num(st.replay_progress) > 0) field(dl, "replay", `${fmt(100 * num(st.replay_progress), 0)} %`);
    field(dl, "tip", `${fmt(num(st.tip_x_mm))}, ${fmt(num(st.tip_y_mm))}, ${fmt(num(st.tip_z_mm))} mm`);
    field(dl, "friction μ", fmt(num(st.friction_mu), 2));
    field(dl, "fault", fault && fault !== "none" ? fault : "none", fault && fault !== "none" ? "bad" : "");
    field(dl, "message", st.message || "–");
    field(dl, "loop", `${fmt(1 / num(loop.period_s, NaN), 0)} Hz, ${num(loop.cycles)} cycles, ` +
      `${num(loop.overruns)} overruns`);
    field(dl, "cycle", `p50 ${fmt(num(loop.cycle_p50_us))} · p99 ${fmt(num(loop.cycle_p99_us))} · ` +
      `max ${fmt(num(loop.cycle_max_us))} µs`);
    field(dl, "jitter max", `${fmt(num(loop.jitter_max_us))} µs` +
      (num(loop.sim_speed) > 0 ? ` (sim ×${fmt(num(loop.sim_speed), 1)})` : ""));
    field(dl, "clients", String(num(st.connected_clients)));
    field(dl, "lease", leaseText(st));
    field(dl, "calibration", num(st.calibration_id) ? `#${st.calibration_id}` : "nominal model");
    field(dl, "tracker time", `${fmt(num(st.tracker_time_s))} s (up ${fmt(num(st.uptime_s), 0)} s)`);

    const ls = $("lease-state");
    ls.textContent = `lease: ${leaseText(st)}`;
    ls.className = "pill " + (st.lease_held ? "held" : "");

    if (fault && fault !== "none") {
      $("fault-code").textContent = fault.toUpperCase();
      $("fault-message").textContent = st.fault_message || st.message || "";
      $("fault-banner").hidden = false;
    } else {
      $("fault-banner").hidden = true;
    }
    if (st.needs_reset) showBanner("reset-banner", `Motion refused until an operator resets: ${st.message || "unclean stop"}`);
    else hideBanner("reset-banner");
    if (st.store_error) showBanner("store-banner", `The store cannot write: ${st.store_error}`);
    else hideBanner("store-banner");
  }

  function leaseText(st) {
    if (!st.lease_held && !st.lease_holder) return "free";
    const who = st.lease_holder || "held";
    const sid = num(st.lease_holder_session_id) ? ` (session ${st.lease_holder_session_id})` : "";
    return who + sid;
  }

  // |F| and the tip's speed across the force (along the wall) for the plot.
  function trackHistory(st) {
    const t = num(st.tracker_time_s, NaN);
    const fx = num(st.force_x_n), fy = num(st.force_y_n);
    const f = Math.hypot(fx, fy);
    const tip = { t, x: num(st.tip_x_mm), y: num(st.tip_y_mm) };
    const last = S.history.length ? S.history[S.history.length - 1] : null;
    if (!Number.isFinite(t)) return;
    if (last && t < last.t) S.history = [];  // the daemon restarted: a new clock
    if (last && t === last.t) return;        // the same snapshot again
    if (S.lastTip && t > S.lastTip.t) {
      const dt = t - S.lastTip.t;
      let vx = (tip.x - S.lastTip.x) / dt, vy = (tip.y - S.lastTip.y) / dt;
      if (f > contactMinN()) {
        const nx = fx / f, ny = fy / f, vn = vx * nx + vy * ny;
        vx -= vn * nx;
        vy -= vn * ny;
      }
      S.speedMmS = 0.5 * S.speedMmS + 0.5 * Math.hypot(vx, vy);
    }
    S.lastTip = tip;
    S.history.push({ t, f, v: S.speedMmS });
    while (S.history.length && S.history[0].t < t - kHistoryS) S.history.shift();
  }

  // The tracker parameters in effect: the current contour's, else the daemon's defaults.
  function params() {
    const id = S.status ? String(num(S.status.contour_id)) : "";
    const c = S.contours.find((c) => String(c.id) === id);
    const p = Object.assign({}, (S.config && S.config.default_params) || {}, (c && c.params) || {});
    const get = (k, d) => num(p[k], d);
    const touch = get("f_touch_n", 3), contact = get("f_contact_min_n", 0.5);
    const bandMin = get("f_band_min_n", -1);
    return {
      touch, contact,
      bandMin: bandMin < 0 ? 0.5 * (touch + contact) : bandMin,
      bandMax: get("f_band_max_n", 4.5),
      jam: get("f_jam_n", 10),
      stopRadiusMm: 1000 * get("stop_radius_m", 0.003),
    };
  }
  const contactMinN = () => params().contact;

  // ---------------------------------------------------------------------------------------
  // A canvas with a world view in millimetres (y up): zoom about the cursor, drag to pan,
  // double-click to fit again.

  class View {
    constructor(canvas, draw) {
      this.canvas = canvas;
      this.drawFn = draw;
      this.scale = 2;          // px per mm
      this.cx = 0; this.cy = 0; // world point at the canvas centre
      this.auto = true;        // fit to the content until the user zooms or pans
      this.dirty = true;
      canvas.addEventListener("wheel", (e) => {
        e.preventDefault();
        const r = canvas.getBoundingClientRect();
        const [wx, wy] = this.toWorld(e.clientX - r.left, e.clientY - r.top);
        const k = Math.exp(-e.deltaY * 0.0015);
        this.scale = Math.min(200, Math.max(0.05, this.scale * k));
        const [sx, sy] = this.toScreen(wx, wy);
        this.cx += (sx - (e.clientX - r.left)) / this.scale;
        this.cy -= (sy - (e.clientY - r.top)) / this.scale;
        this.auto = false;
        this.dirty = true;
      }, { passive: false });
      let drag = null;
      canvas.addEventListener("pointerdown", (e) => {
        drag = { x: e.clientX, y: e.clientY };
        canvas.setPointerCapture(e.pointerId);
      });
      canvas.addEventListener("pointermove", (e) => {
        if (!drag) return;
        this.cx -= (e.clientX - drag.x) / this.scale;
        this.cy += (e.clientY - drag.y) / this.scale;
        drag = { x: e.clientX, y: e.clientY };
        this.auto = false;
        this.dirty = true;
      });
      const end = () => { drag = null; };
      canvas.addEventListener("pointerup", end);
      canvas.addEventListener("pointercancel", end);
      canvas.addEventListener("dblclick", () => { this.auto = true; this.dirty = true; });
    }
    get w() { return this.canvas.clientWidth; }
    get h() { return this.canvas.clientHeight; }
    toScreen(x, y) { return [this.w / 2 + (x - this.cx) * this.scale, this.h / 2 - (y - this.cy) * this.scale]; }
    toWorld(sx, sy) { return [this.cx + (sx - this.w / 2) / this.scale, this.cy - (sy - this.h / 2) / this.scale]; }
    fit(box, minSpanMm = 60) {
      if (!box) return;
      const spanX = Math.max(box.x1 - box.x0, minSpanMm), spanY = Math.max(box.y1 - box.y0, minSpanMm);
      this.cx = (box.x0 + box.x1) / 2;
      this.cy = (box.y0 + box.y1) / 2;
      this.scale = Math.min(this.w / (spanX * 1.15), this.h / (spanY * 1.15));
    }
    render() {
      const c = this.canvas, dpr = window.devicePixelRatio || 1;
      const w = Math.max(1, Math.round(c.clientWidth * dpr)), h = Math.max(1, Math.round(c.clientHeight * dpr));
      if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
      const g = c.getContext("2d");
      g.setTransform(dpr, 0, 0, dpr, 0, 0);
      g.clearRect(0, 0, this.w, this.h);
      this.drawFn(g, this);
      this.dirty = false;
    }
  }

  function growBox(box, x, y, r = 0) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) return box;
    if (!box) return { x0: x - r, y0: y - r, x1: x + r, y1: y + r };
    box.x0 = Math.min(box.x0, x - r); box.y0 = Math.min(box.y0, y - r);
    box.x1 = Math.max(box.x1, x + r); box.y1 = Math.max(box.y1, y + r);
    return box;
  }

  // Grid lines at a round spacing (1, 2, 5 x 10^k mm) about 60 px apart, and a scale bar.
  function drawGrid(g, v) {
    const target = 60 / v.scale;
    const p = Math.pow(10, Math.floor(Math.log10(target)));
    const step = [1, 2, 5, 10].map((k) => k * p).find((s) => s >= target) || 10 * p;
    const [x0, y1] = v.toWorld(0, 0), [x1, y0] = v.toWorld(v.w, v.h);
    g.lineWidth = 1;
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const [sx] = v.toScreen(x, 0);
      g.strokeStyle = Math.abs(x) < step / 2 ? "#9fb2c4" : "#dbe3ea";
      g.beginPath(); g.moveTo(Math.round(sx) + 0.5, 0); g.lineTo(Math.round(sx) + 0.5, v.h); g.stroke();
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const [, sy] = v.toScreen(0, y);
      g.strokeStyle = Math.abs(y) < step / 2 ? "#9fb2c4" : "#dbe3ea";
      g.beginPath(); g.moveTo(0, Math.round(sy) + 0.5); g.lineTo(v.w, Math.round(sy) + 0.5); g.stroke();
    }
    const len = step * v.scale;
    g.strokeStyle = "#334"; g.fillStyle = "#334"; g.lineWidth = 2;
    g.beginPath(); g.moveTo(12, v.h - 14); g.lineTo(12 + len, v.h - 14); g.stroke();
    g.font = "11px sans-serif";
    g.fillText(`${step >= 1 ? step.toFixed(0) : step} mm`, 14, v.h - 20);
  }

  function polyline(g, v, pts, xk, yk, closed) {
    if (pts.length < 2) return 0;
    g.beginPath();
    const [sx, sy] = v.toScreen(pts[0][xk], pts[0][yk]);
    g.moveTo(sx, sy);
    for (let i = 1; i < pts.length; i++) {
      const [x, y] = v.toScreen(pts[i][xk], pts[i][yk]);
      g.lineTo(x, y);
    }
    if (closed) g.closePath();
    g.stroke();
    return pts.length;
  }

  function arrow(g, x0, y0, x1, y1, head = 8) {
    const a = Math.atan2(y1 - y0, x1 - x0);
    g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
    g.beginPath();
    g.moveTo(x1, y1);
    g.lineTo(x1 - head * Math.cos(a - 0.4), y1 - head * Math.sin(a - 0.4));
    g.lineTo(x1 - head * Math.cos(a + 0.4), y1 - head * Math.sin(a + 0.4));
    g.closePath(); g.fill();
  }

  // ---------------------------------------------------------------------------------------
  // The live table view

  function drawTable(g, v) {
    const st = S.status || {};
    const pts = S.live.points;
    const lines = st.search_lines || [];
    const tip = S.status ? { x: num(st.tip_x_mm), y: num(st.tip_y_mm) } : null;
    const pr = params();
    if (v.auto) {
      // The outline and the probe once there is an outline; the search raster before.
      let box = null;
      for (const p of pts) { box = growBox(box, p.x, p.y); box = growBox(box, p.rx, p.ry); }
      if (pts.length < 2) {
        for (const s of lines) {
          box = growBox(box, num(s.x0_mm), num(s.y0_mm));
          box = growBox(box, num(s.x1_mm), num(s.y1_mm));
        }
      }
      if (tip) box = growBox(box, tip.x, tip.y, 10);
      // Nothing traced yet: about a sample part's size round the tip.
      v.fit(box || { x0: -60, y0: -60, x1: 60, y1: 60 }, pts.length || lines.length ? 60 : 120);
    }
    g.fillStyle = "#f4f7fa";
    g.fillRect(0, 0, v.w, v.h);
    drawGrid(g, v);

    // Search raster: dashed approach lines with their direction, in the order tried.
    g.save();
    g.setLineDash([6, 5]);
    g.strokeStyle = "#8a63d2"; g.fillStyle = "#8a63d2"; g.lineWidth = 1.2;
    lines.forEach((s, i) => {
      const [x0, y0] = v.toScreen(num(s.x0_mm), num(s.y0_mm));
      const [x1, y1] = v.toScreen(num(s.x1_mm), num(s.y1_mm));
      arrow(g, x0, y0, x1, y1, 7);
      g.font = "10px sans-serif";
      g.fillText(String(i + 1), x0 + 3, y0 - 3);
    });
    g.restore();
    S.drawn.searchLines = lines.length;

    // Raw (FK + tip radius) lighter, compensated on top.
    const closed = !!st.closed && S.live.id === String(num(st.contour_id));
    g.lineJoin = "round";
    g.strokeStyle = "#e2a8a0"; g.lineWidth = 1.5;
    S.drawn.raw = polyline(g, v, pts, "rx", "ry", closed);
    g.strokeStyle = "#0b5394"; g.lineWidth = 2.2;
    S.drawn.compensated = polyline(g, v, pts, "x", "y", closed);
    if (pts.length === 1) {
      const [sx, sy] = v.toScreen(pts[0].x, pts[0].y);
      g.fillStyle = "#0b5394"; g.beginPath(); g.arc(sx, sy, 2.5, 0, 2 * Math.PI); g.fill();
      S.drawn.compensated = 1;
    }

    // Stop circle round the first contact point.
    if (pts.length) {
      const [sx, sy] = v.toScreen(pts[0].x, pts[0].y);
      g.save();
      g.setLineDash([3, 3]);
      g.strokeStyle = "#2e8b57"; g.lineWidth = 1.5;
      g.beginPath(); g.arc(sx, sy, Math.max(3, pr.stopRadiusMm * v.scale), 0, 2 * Math.PI); g.stroke();
      g.restore();
    }

    if (tip) {
      // The probe tip at its radius, its centre, and the force on the part from the tip.
      const [sx, sy] = v.toScreen(tip.x, tip.y);
      g.fillStyle = "rgba(255, 165, 0, 0.35)"; g.strokeStyle = "#c77800"; g.lineWidth = 1.5;
      g.beginPath(); g.arc(sx, sy, Math.max(4, S.tipRadiusMm * v.scale), 0, 2 * Math.PI); g.fill(); g.stroke();
      g.fillStyle = "#c77800";
      g.beginPath(); g.arc(sx, sy, 2, 0, 2 * Math.PI); g.fill();
      const fx = num(st.force_x_n), fy = num(st.force_y_n), f = Math.hypot(fx, fy);
      if (f > 0.05) {
        g.strokeStyle = "#d0312d"; g.fillStyle = "#d0312d"; g.lineWidth = 2;
        arrow(g, sx, sy, sx + fx * kForcePxPerN, sy - fy * kForcePxPerN);
        g.font = "11px sans-serif";
        g.fillText(`${f.toFixed(2)} N`, sx + fx * kForcePxPerN + 6, sy - fy * kForcePxPerN);
      }
    }
    g.fillStyle = "#334"; g.font = "12px sans-serif";
    g.fillText(`${pts.length} points${S.live.id ? " of contour #" + S.live.id : ""}`, 10, 16);
  }

  // ---------------------------------------------------------------------------------------
  // Force gauge and plot

  function drawGauge() {
    const c = $("gauge"), dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    const pr = params();
    const st = S.status || {};
    const f = Math.hypot(num(st.force_x_n), num(st.force_y_n));
    const fmax = Math.max(pr.jam * 1.2, f * 1.05);
    const x0 = 8, x1 = w - 8, y = 22, bh = 16;
    const X = (v) => x0 + (x1 - x0) * Math.min(1, Math.max(0, v / fmax));
    g.fillStyle = "#e8edf2"; g.fillRect(x0, y, x1 - x0, bh);
    g.fillStyle = "#cfd8e0"; g.fillRect(x0, y, X(pr.contact) - x0, bh);
    g.fillStyle = "#9bd3a6"; g.fillRect(X(pr.bandMin), y, X(pr.bandMax) - X(pr.bandMin), bh);
    g.fillStyle = "#f1b5b0"; g.fillRect(X(pr.jam), y, x1 - X(pr.jam), bh);
    g.strokeStyle = "#2e8b57"; g.lineWidth = 1;
    g.beginPath(); g.moveTo(X(pr.touch), y - 3); g.lineTo(X(pr.touch), y + bh + 3); g.stroke();
    g.strokeStyle = "#d0312d"; g.lineWidth = 2;
    g.beginPath(); g.moveTo(X(pr.jam), y - 4); g.lineTo(X(pr.jam), y + bh + 4); g.stroke();
    const inBand = f >= pr.bandMin && f <= pr.bandMax;
    g.fillStyle = f >= pr.jam ? "#d0312d" : inBand ? "#1e6b3a" : "#333";
    g.beginPath(); g.moveTo(X(f), y + bh + 1); g.lineTo(X(f) - 6, y + bh + 11); g.lineTo(X(f) + 6, y + bh + 11); g.fill();
    g.fillRect(X(f) - 1, y - 2, 2, bh + 4);
    g.font = "12px sans-serif"; g.fillStyle = "#223";
    g.fillText(`|F| ${f.toFixed(2)} N  ${inBand ? "in the band" : f >= pr.jam ? "JAM" : f < pr.contact ? "no contact" : "outside the band"}`, x0, 14);
    g.font = "10px sans-serif"; g.fillStyle = "#556";
    g.fillText(`band ${pr.bandMin.toFixed(2)}–${pr.bandMax.toFixed(2)} N · touch ${pr.touch.toFixed(1)} · jam ${pr.jam.toFixed(1)} N`, x0, y + bh + 24);
    $("gauge").dataset.force = f.toFixed(3);
  }

  function drawPlot() {
    const c = $("plot"), dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    const pr = params();
    const H = S.history;
    const l = 34, r = w - 38, t = 8, b = h - 18;
    const tEnd = H.length ? H[H.length - 1].t : kHistoryS, tStart = tEnd - kHistoryS;
    const fmax = Math.max(pr.jam * 1.1, ...H.map((p) => p.f));
    const vmax = Math.max(10, ...H.map((p) => p.v)) * 1.1;
    const X = (tt) => l + (r - l) * (tt - tStart) / kHistoryS;
    const YF = (f) => b - (b - t) * Math.min(1, f / fmax);
    const YV = (v) => b - (b - t) * Math.min(1, v / vmax);
    g.fillStyle = "#fff"; g.fillRect(0, 0, w, h);
    g.fillStyle = "rgba(46, 139, 87, 0.15)";
    g.fillRect(l, YF(pr.bandMax), r - l, YF(pr.bandMin) - YF(pr.bandMax));
    g.strokeStyle = "#d0312d"; g.lineWidth = 1; g.setLineDash([4, 3]);
    g.beginPath(); g.moveTo(l, YF(pr.jam)); g.lineTo(r, YF(pr.jam)); g.stroke();
    g.setLineDash([]);
    g.strokeStyle = "#aab"; g.strokeRect(l, t, r - l, b - t);
    g.font = "10px sans-serif"; g.fillStyle = "#556";
    g.fillText(`${fmax.toFixed(0)} N`, 2, t + 8); g.fillText("0", l - 10, b);
    g.fillText(`${vmax.toFixed(0)}`, r + 3, t + 8); g.fillText("mm/s", r + 3, t + 20);
    g.fillText(`last ${kHistoryS} s`, l, h - 4);
    const line = (key, Y, colour) => {
      if (H.length < 2) return;
      g.strokeStyle = colour; g.lineWidth = 1.5;
      g.beginPath();
      H.forEach((p, i) => (i ? g.lineTo(X(p.t), Y(p[key])) : g.moveTo(X(p.t), Y(p[key]))));
      g.stroke();
    };
    line("v", YV, "#8a63d2");
    line("f", YF, "#d0312d");
  }

  // ---------------------------------------------------------------------------------------
  // Stored contours

  function exportLinks(id) {
    const span = el("span", { class: "exports" });
    for (const ext of ["csv", "json", "svg", "dxf"]) {
      span.append(el("a", { href: `/export/${id}.${ext}`, download: `contour-${id}.${ext}`, class: `export-${ext}`, text: ext.toUpperCase() }));
    }
    return span;
  }

  function contourSummary(c) {
    const flags = [c.closed ? "closed" : "open", c.complete ? "complete" : c.in_progress ? "recording" : "incomplete"];
    const fault = enumName(c.fault, "FAULT_");
    if (fault && fault !== "none") flags.push(`fault ${fault}`);
    return `${num(c.point_count)} points · ${fmt(num(c.perimeter_mm))} mm · ${flags.join(", ")}`;
  }

  function renderContours() {
    const ul = $("contour-list");
    ul.replaceChildren();
    $("contour-total").textContent = `(${S.total})`;
    const sorted = [...S.contours].sort((a, b) => num(b.id) - num(a.id));
    for (const c of sorted) {
      const id = String(c.id);
      // A contour still being recorded has no stable thumbnail yet.
      const thumb = c.in_progress || num(c.point_count) < 2
        ? el("div", { class: "thumb recording", text: c.in_progress ? "recording…" : "no outline" })
        : el("img", { class: "thumb", src: `/export/${id}.svg`, alt: `outline of contour ${id}`, loading: "lazy" });
      const when = num(c.created_unix_ms) ? new Date(num(c.created_unix_ms)).toLocaleString() : "";
      const li = el("li", { class: "contour", "data-id": id },
        el("a", { href: `#contour/${id}`, class: "thumb-link" }, thumb),
        el("div", { class: "meta" },
          el("a", { href: `#contour/${id}`, class: "name", text: `#${id} ${c.name || ""}` }),
          el("div", { class: "summary", text: contourSummary(c) }),
          el("div", { class: "when", text: `${when}${c.object ? " · " + c.object : ""}${num(c.parent_id) ? " · replay of #" + c.parent_id : ""}` }),
          exportLinks(id)));
      ul.append(li);
    }
    if (!sorted.length) ul.append(el("li", { class: "empty", text: "No stored contours yet." }));
    for (const sel of document.querySelectorAll("select.closed-contours")) {
      const keep = sel.value;
      sel.replaceChildren();
      for (const c of sorted.filter((c) => c.closed && !c.in_progress)) {
        sel.append(el("option", { value: String(c.id), text: `#${c.id} ${c.name || ""}` }));
      }
      if ([...sel.options].some((o) => o.value === keep)) sel.value = keep;
    }
    table.dirty = true;
    plotsDirty = true;
  }

  // ---------------------------------------------------------------------------------------
  // One contour's page (#contour/ID), with the comparison's deviations when there is one

  function route() {
    const m = /^#contour\/(\d+)$/.exec(location.hash);
    const inContour = !!m;
    $("live-view").hidden = inContour;
    $("contours-panel").hidden = inContour;
    $("contour-view").hidden = !inContour;
    if (inContour) {
      S.contourView = { id: m[1], info: null, points: [], comparison: null, loading: true };
      $("cv-title").textContent = `contour #${m[1]}`;
      $("cv-exports").replaceChildren(exportLinks(m[1]));
      $("cv-fields").replaceChildren();
      $("cv-compare").replaceChildren(el("p", { text: "loading…" }));
      contourCanvas.auto = true;
      requestContourView();
    } else {
      S.contourView = null;
      table.dirty = true;
    }
    contourCanvas.dirty = true;
  }

  function requestContourView() {
    if (!S.contourView) return;
    S.contourView.requestId = S.nextId++;
    send({ type: "get_contour", id: S.contourView.requestId, contour_id: S.contourView.id });
  }

  function onContour(m) {
    if (!S.contourView) return;
    const info = m.info || {};
    if (String(info.id || S.contourView.id) !== S.contourView.id) return;
    S.contourView = {
      id: S.contourView.id, info, points: (m.points || []).map(point), comparison: m.comparison || null,
      loading: false, requestId: S.contourView.requestId,
    };
    $("cv-title").textContent = `contour #${S.contourView.id} ${info.name || ""}`;
    const dl = $("cv-fields");
    dl.replaceChildren();
    field(dl, "summary", contourSummary(info));
    field(dl, "mode", enumName(info.mode, "TRACE_MODE_") || "–");
    field(dl, "direction", enumName(info.direction, "DIRECTION_") || "–");
    field(dl, "duration", `${fmt(num(info.duration_s))} s`);
    field(dl, "created", num(info.created_unix_ms) ? new Date(num(info.created_unix_ms)).toLocaleString() : "–");
    field(dl, "object", info.object || "–");
    field(dl, "backend", info.backend || "–");
    field(dl, "calibration", info.calibration || "none");
    field(dl, "start", `${fmt(num(info.start_x_mm))}, ${fmt(num(info.start_y_mm))} mm, heading ${fmt(num(info.heading_deg))}°`);
    if (num(info.parent_id)) field(dl, "reference", `#${info.parent_id}`);
    if (info.fault_message) field(dl, "fault", info.fault_message, "bad");
    const cmp = S.contourView.comparison;
    const box = $("cv-compare");
    box.replaceChildren();
    if (cmp) {
      const tol = num(cmp.tolerance_mm, 0.1);
      box.append(
        el("h3", { text: `Deviation from #${cmp.reference_id} (${cmp.method || "comparison"})` }),
        el("p", { text: `rms ${fmt(num(cmp.rms_mm), 3)} mm · out ${fmt(num(cmp.max_out_mm), 3)} mm · in ${fmt(num(cmp.max_in_mm), 3)} mm · tolerance ${fmt(tol, 3)} mm` }),
        el("div", { class: "dev-scale" },
          el("span", { text: `in ${fmt(-2 * tol, 2)}` }), el("i", { class: "dev-bar" }), el("span", { text: `out +${fmt(2 * tol, 2)} mm` })));
      const ul = el("ul", { class: "features" });
      const features = cmp.features || [];
      for (const f of features.slice(0, 10)) {
        ul.append(el("li", { text: `${enumName(f.kind, "KIND_")} at s=${fmt(num(f.s_mm))} mm: ${fmt(num(f.height_mm), 3)} mm high, ${fmt(num(f.length_mm))} mm long` }));
      }
      if (features.length > 10) ul.append(el("li", { class: "muted", text: `and ${features.length - 10} smaller` }));
      if (features.length) box.append(ul);
      else box.append(el("p", { text: "No feature beyond the tolerance." }));
    } else {
      box.append(el("p", { class: "muted", text: "No reference to compare with." }));
    }
    contourCanvas.dirty = true;
  }

  // Diverging colour: blue where the part stands in, red where it stands out, grey within a
  // small fraction of the tolerance.
  function deviationColour(d, tol) {
    const k = Math.max(-1, Math.min(1, d / (2 * tol)));
    const a = Math.abs(k);
    const [r, g, b] = k >= 0 ? [208, 49, 45] : [30, 96, 200];
    const mix = (c) => Math.round(190 + (c - 190) * a);
    return `rgb(${mix(r)}, ${mix(g)}, ${mix(b)})`;
  }

  function drawContourView(g, v) {
    const cv = S.contourView;
    g.fillStyle = "#f4f7fa";
    g.fillRect(0, 0, v.w, v.h);
    if (!cv) return;
    const cmp = cv.comparison;
    const al = cmp && cmp.alignment ? cmp.alignment : {};
    const th = num(al.theta_deg) * Math.PI / 180, ct = Math.cos(th), sn = Math.sin(th);
    // Deviations lie on the reference; the alignment carries them onto this contour's frame.
    const devs = cmp ? (cmp.deviations || []).map((d) => ({
      x: ct * num(d.x_mm) - sn * num(d.y_mm) + num(al.x_mm),
      y: sn * num(d.x_mm) + ct * num(d.y_mm) + num(al.y_mm),
      d: num(d.d_mm),
    })) : [];
    if (v.auto) {
      let box = null;
      for (const p of cv.points) box = growBox(box, p.x, p.y);
      for (const p of devs) box = growBox(box, p.x, p.y);
      v.fit(box || { x0: -60, y0: -60, x1: 60, y1: 60 }, 10);
    }
    drawGrid(g, v);
    const closed = !!(cv.info && cv.info.closed);
    g.lineJoin = "round";
    g.strokeStyle = "#e2a8a0"; g.lineWidth = 1.2;
    polyline(g, v, cv.points, "rx", "ry", closed);
    g.strokeStyle = devs.length ? "#7a8a9a" : "#0b5394"; g.lineWidth = devs.length ? 1 : 2.2;
    polyline(g, v, cv.points, "x", "y", closed);
    if (devs.length) {
      const tol = num(cmp.tolerance_mm, 0.1);
      g.lineWidth = 4; g.lineCap = "round";
      for (let i = 1; i < devs.length; i++) {
        const [x0, y0] = v.toScreen(devs[i - 1].x, devs[i - 1].y), [x1, y1] = v.toScreen(devs[i].x, devs[i].y);
        g.strokeStyle = deviationColour(0.5 * (devs[i - 1].d + devs[i].d), tol);
        g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
      }
      g.lineCap = "butt";
    }
    if (cv.points.length) {
      const [sx, sy] = v.toScreen(cv.points[0].x, cv.points[0].y);
      g.fillStyle = "#2e8b57"; g.beginPath(); g.arc(sx, sy, 4, 0, 2 * Math.PI); g.fill();
    }
    g.fillStyle = "#334"; g.font = "12px sans-serif";
    g.fillText(cv.loading ? "loading…" : `${cv.points.length} points${devs.length ? ", " + devs.length + " deviations" : ""}`, 10, 16);
    cv.drawn = cv.points.length;
    cv.drawnDeviations = devs.length;
  }

  // ---------------------------------------------------------------------------------------
  // Controls

  function optionalNumber(form, name) {
    const v = form.elements[name].value.trim();
    return v === "" ? undefined : Number(v);
  }

  function wireControls() {
    $("estop").addEventListener("click", () => action("estop"));
    for (const b of document.querySelectorAll("button[data-action]")) {
      b.addEventListener("click", () => action(b.dataset.action));
    }
    $("trace-form").addEventListener("submit", (e) => {
      e.preventDefault();
      const f = e.target;
      const args = { mode: f.elements.mode.value, search: f.elements.search.checked };
      for (const k of ["start_x_mm", "start_y_mm", "heading_deg"]) {
        const v = optionalNumber(f, k);
        if (v !== undefined) args[k] = v;
      }
      if ((args.start_x_mm === undefined) !== (args.start_y_mm === undefined)) {
        log("start trace: give both start x and start y, or neither", "error");
        return;
      }
      action("start_trace", args);
    });
    $("replay-form").addEventListener("submit", (e) => {
      e.preventDefault();
      const f = e.target;
      if (!f.elements.contour_id.value) { log("replay: no closed contour to replay", "error"); return; }
      const args = { contour_id: f.elements.contour_id.value, mode: f.elements.mode.value };
      const loc = optionalNumber(f, "location_id");
      if (loc !== undefined) args.location_id = String(loc);
      action("replay", args);
    });
    $("locate-form").addEventListener("submit", (e) => {
      e.preventDefault();
      const f = e.target;
      if (!f.elements.reference_id.value) { log("locate: no closed contour to locate", "error"); return; }
      const args = { reference_id: f.elements.reference_id.value };
      const n = optionalNumber(f, "touches");
      if (n !== undefined) args.touches = n;
      action("locate", args);
    });
    $("calibrate-form").addEventListener("submit", (e) => {
      e.preventDefault();
      // The part file is read here and sent as text: contour-web reads no file on its host.
      const file = e.target.elements.artefact.files[0];
      if (!file) return;
      file.text().then(
        (text) => action("calibrate", { artefact_json: text, artefact_name: file.name }),
        (err) => log(`calibrate: cannot read ${file.name}: ${err}`, "error"));
    });
    $("fit").addEventListener("click", () => { table.auto = true; table.dirty = true; });
  }

  // ---------------------------------------------------------------------------------------
  // Drawing loop: canvases are redrawn on the next frame after something changed.

  const table = new View($("table"), drawTable);
  const contourCanvas = new View($("cv-canvas"), drawContourView);
  S.views = { table, contour: contourCanvas };
  let plotsDirty = true;
  function redrawAll() { table.dirty = true; contourCanvas.dirty = true; plotsDirty = true; }
  window.addEventListener("resize", redrawAll);

  function frame() {
    if (!$("live-view").hidden) {
      if (table.dirty) table.render();
      if (plotsDirty) { drawGauge(); drawPlot(); plotsDirty = false; }
    }
    if (!$("contour-view").hidden && contourCanvas.dirty) contourCanvas.render();
    requestAnimationFrame(frame);
  }

  renderRole();
  renderContours();
  wireControls();
  window.addEventListener("hashchange", route);
  route();
  connect();
  requestAnimationFrame(frame);
})();
