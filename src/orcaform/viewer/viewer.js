// orcaform viewer: draws one run from the JSON inlined in the page (no library, no network).
//
// Three parts that do not know each other's insides:
//   1. Run      -- the data layout: decodes the payload and answers questions
//                  (position of agent i at row k, its slot, speed, error, ...).
//   2. View     -- a 2-D drawing of the run seen along one pair of axes (x-y top view, and
//                  x-z side view for 3-D runs), with its own pan and zoom.
//   3. Chart, controls, panel and the test hook -- read the Run, drive the current row.
(function () {
  "use strict";

  // ------------------------------------------------------------------ 1. data layout
  function decode(b64, Type) {
    const bin = atob(b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    // the payload is little-endian; so is every browser platform in use (checked below)
    return new Type(bytes.buffer);
  }
  if (new Uint8Array(new Uint16Array([1]).buffer)[0] !== 1) {
    throw new Error("orcaform viewer: big-endian platform not supported");
  }

  function Run(raw) {
    const T = raw.T, n = raw.n, d = raw.dim;
    this.raw = raw;
    this.T = T; this.n = n; this.dim = d;
    this.time = decode(raw.time, Float64Array);
    this.P = decode(raw.positions, Float32Array);      // (T, n, d)
    this.S = decode(raw.speed, Float32Array);          // (T, n)
    this.E = decode(raw.error, Float32Array);          // (T, n)
    this.L = decode(raw.leader, Float32Array);         // (T, d)
    this.clearance = decode(raw.clearance, Float32Array);
    this.errorMax = decode(raw.error_max, Float32Array);
    this.errorRms = decode(raw.error_rms, Float32Array);
    this.H = decode(raw.phase_offsets, Float32Array);  // (phases, n, d)
    this.phaseRows = raw.phase_rows;
    this.radius = raw.radius;
    this.geometry = raw.geometry;
    this.events = raw.events;
    let dtMin = Infinity;
    for (let k = 1; k < Math.min(T, 50); k++) dtMin = Math.min(dtMin, this.time[k] - this.time[k - 1]);
    this.timeDecimals = isFinite(dtMin) && dtMin > 0
      ? Math.min(6, Math.max(2, Math.ceil(-Math.log10(dtMin) - 1e-9))) : 2;
    // bounds of everything drawn, per axis
    const lo = new Array(d).fill(Infinity), hi = new Array(d).fill(-Infinity);
    for (let k = 0; k < T; k++) {
      for (let i = 0; i < n; i++) {
        for (let a = 0; a < d; a++) {
          const v = this.P[(k * n + i) * d + a], r = this.radius[i];
          if (v - r < lo[a]) lo[a] = v - r;
          if (v + r > hi[a]) hi[a] = v + r;
        }
      }
      if (raw.formation) {
        for (let a = 0; a < d; a++) {
          const v = this.L[k * d + a];
          if (v < lo[a]) lo[a] = v;
          if (v > hi[a]) hi[a] = v;
        }
      }
    }
    for (const ob of this.geometry.obstacles) {
      for (const p of ob) {
        for (let a = 0; a < 2; a++) { lo[a] = Math.min(lo[a], p[a]); hi[a] = Math.max(hi[a], p[a]); }
      }
    }
    for (const so of this.geometry.solids || []) {
      for (let a = 0; a < Math.min(d, so.kind === "sphere" ? so.center.length : so.min.length); a++) {
        const l = so.kind === "sphere" ? so.center[a] - so.radius : so.min[a];
        const h = so.kind === "sphere" ? so.center[a] + so.radius : so.max[a];
        lo[a] = Math.min(lo[a], l); hi[a] = Math.max(hi[a], h);
      }
    }
    this.lo = lo; this.hi = hi;
  }
  // agents (0-based) whose disc overlaps another's at row k (only rows with a collision)
  Run.prototype.overlapping = function (k) {
    if (!(this.clearance[k] < 0)) return [];
    const out = new Set(), n = this.n, d = this.dim;
    for (let i = 0; i < n; i++) {
      for (let j = i + 1; j < n; j++) {
        let s2 = 0;
        for (let a = 0; a < d; a++) { const q = this.pos(k, i, a) - this.pos(k, j, a); s2 += q * q; }
        const rr = this.radius[i] + this.radius[j];
        if (s2 < rr * rr) { out.add(i); out.add(j); }
      }
    }
    return [...out];
  };
  Run.prototype.t = function (k) { return this.time[k]; };
  Run.prototype.pos = function (k, i, a) { return this.P[(k * this.n + i) * this.dim + a]; };
  Run.prototype.leader = function (k, a) { return this.L[k * this.dim + a]; };
  Run.prototype.speed = function (k, i) { return this.S[k * this.n + i]; };
  Run.prototype.error = function (k, i) { return this.E[k * this.n + i]; };
  Run.prototype.phase = function (k) {
    let p = 0;
    while (p + 1 < this.phaseRows.length && this.phaseRows[p + 1] <= k) p++;
    return p;
  };
  // where agent i should be at row k: leader + offset (goal scenarios: the goal itself)
  Run.prototype.slot = function (k, i, a) {
    const p = this.phase(k);
    return this.leader(k, a) + this.H[(p * this.n + i) * this.dim + a];
  };
  // row whose time is nearest to t (times are increasing)
  Run.prototype.rowAt = function (t) {
    const time = this.time;
    let lo = 0, hi = this.T - 1;
    if (!(t > time[0])) return 0;
    if (t >= time[hi]) return hi;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (time[mid] <= t) lo = mid; else hi = mid;
    }
    return (t - time[lo] <= time[hi] - t) ? lo : hi;
  };
  Run.prototype.formatTime = function (t) {
    let s = t.toFixed(this.timeDecimals);
    while (s.length > 0 && /\.\d{3,}$/.test(s) && s.endsWith("0")) s = s.slice(0, -1);
    return s;
  };

  // ------------------------------------------------------------------ colours
  const TAB10 = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]];
  function hslToRgb(h, s, l) {
    const f = (m) => {
      const k = (m + h / 30) % 12, a = s * Math.min(l, 1 - l);
      return Math.round(255 * (l - a * Math.max(-1, Math.min(k - 3, 9 - k, 1))));
    };
    return [f(0), f(8), f(4)];
  }
  function agentColors(n) {
    const out = [];
    for (let i = 0; i < n; i++) out.push(n <= 10 ? TAB10[i] : hslToRgb((300 * i) / Math.max(n - 1, 1), 0.75, 0.45));
    return out;
  }
  const rgb = (c, alpha) => alpha === undefined ? `rgb(${c[0]},${c[1]},${c[2]})` : `rgba(${c[0]},${c[1]},${c[2]},${alpha})`;
  const darker = (c) => [Math.round(c[0] * 0.55), Math.round(c[1] * 0.55), Math.round(c[2] * 0.55)];

  // ------------------------------------------------------------------ 2. views
  const AXIS_NAMES = ["x", "y", "z"];

  function View(container, run, axes, title, state) {
    this.run = run; this.axes = axes; this.state = state;
    const box = document.createElement("div");
    box.className = "view";
    this.canvas = document.createElement("canvas");
    this.canvas.id = "view-" + AXIS_NAMES[axes[0]] + AXIS_NAMES[axes[1]];
    box.appendChild(this.canvas);
    const label = document.createElement("div");
    label.className = "view-title";
    label.textContent = title;
    box.appendChild(label);
    container.appendChild(box);
    this.ctx = this.canvas.getContext("2d");
    this.cx = 0; this.cy = 0; this.scale = 10;  // world centre and pixels per metre
    this.fitted = false;
    this.installMouse();
  }
  View.prototype.resize = function () {
    const dpr = window.devicePixelRatio || 1, r = contentBox(this.canvas);
    this.w = Math.max(1, r.width); this.h = Math.max(1, r.height);
    this.canvas.width = Math.round(this.w * dpr); this.canvas.height = Math.round(this.h * dpr);
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    if (!this.fitted) this.fit();
  };
  View.prototype.fit = function () {
    const run = this.run, [a, b] = this.axes, pad = 0.06;
    const wx = Math.max(run.hi[a] - run.lo[a], 1e-6), wy = Math.max(run.hi[b] - run.lo[b], 1e-6);
    this.scale = Math.min(this.w / wx, this.h / wy) * (1 - 2 * pad);
    this.cx = (run.lo[a] + run.hi[a]) / 2; this.cy = (run.lo[b] + run.hi[b]) / 2;
    this.fitted = true;
  };
  // centre on the given agents (0-based) at row k; span = how much of the view they fill
  View.prototype.focus = function (ids, k, span) {
    const run = this.run, [a, b] = this.axes;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const i of ids) {
      const r = run.radius[i];
      x0 = Math.min(x0, run.pos(k, i, a) - r); x1 = Math.max(x1, run.pos(k, i, a) + r);
      y0 = Math.min(y0, run.pos(k, i, b) - r); y1 = Math.max(y1, run.pos(k, i, b) + r);
    }
    if (!isFinite(x0)) return;
    this.cx = (x0 + x1) / 2; this.cy = (y0 + y1) / 2;
    this.scale = Math.min(this.w / (x1 - x0), this.h / (y1 - y0)) * (span || 0.35);
    this.fitted = true;
  };
  View.prototype.toScreen = function (x, y) {
    return [this.w / 2 + (x - this.cx) * this.scale, this.h / 2 - (y - this.cy) * this.scale];
  };
  View.prototype.toWorld = function (px, py) {
    return [this.cx + (px - this.w / 2) / this.scale, this.cy - (py - this.h / 2) / this.scale];
  };
  View.prototype.installMouse = function () {
    const cv = this.canvas;
    let drag = null;
    cv.addEventListener("mousedown", (e) => {
      drag = { x: e.clientX, y: e.clientY, cx: this.cx, cy: this.cy };
      cv.classList.add("dragging");
    });
    window.addEventListener("mouseup", () => { drag = null; cv.classList.remove("dragging"); });
    cv.addEventListener("mousemove", (e) => {
      if (drag) {
        this.cx = drag.cx - (e.clientX - drag.x) / this.scale;
        this.cy = drag.cy + (e.clientY - drag.y) / this.scale;
        this.state.redraw();
      }
      this.state.hover(this, e);
    });
    cv.addEventListener("mouseleave", () => this.state.hover(null, null));
    cv.addEventListener("wheel", (e) => {
      e.preventDefault();
      const r = contentBox(cv), px = e.clientX - r.left, py = e.clientY - r.top;
      const [wx, wy] = this.toWorld(px, py);
      this.scale *= Math.exp(-e.deltaY * 0.0015);
      this.scale = Math.min(Math.max(this.scale, 1e-3), 1e6);
      // keep the point under the cursor where it is
      this.cx = wx - (px - this.w / 2) / this.scale;
      this.cy = wy + (py - this.h / 2) / this.scale;
      this.state.redraw();
    }, { passive: false });
    cv.addEventListener("dblclick", () => { this.fit(); this.state.redraw(); });
  };
  // the agent (0-based) under the canvas point (px, py), or -1
  View.prototype.agentAt = function (k, px, py) {
    const run = this.run, [a, b] = this.axes;
    let best = -1, bestD = Infinity;
    for (let i = 0; i < run.n; i++) {
      const [sx, sy] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
      const dd = Math.hypot(sx - px, sy - py);
      if (dd <= run.radius[i] * this.scale + 4 && dd < bestD) { best = i; bestD = dd; }
    }
    return best;
  };

  // the drawing area of a canvas: its content box (inside the CSS border), viewport px
  function contentBox(cv) {
    const r = cv.getBoundingClientRect();
    return { left: r.left + cv.clientLeft, top: r.top + cv.clientTop, width: cv.clientWidth, height: cv.clientHeight };
  }
  const OVERLAP_RED = "#d50000";
  function arrowHead(ctx, [x1, y1], [x2, y2]) {
    const dx = x2 - x1, dy = y2 - y1, len = Math.hypot(dx, dy);
    if (len < 12) return;
    const ux = dx / len, uy = dy / len, mx = x1 + 0.55 * dx, my = y1 + 0.55 * dy;
    ctx.beginPath();
    ctx.moveTo(mx + 6 * ux, my + 6 * uy);
    ctx.lineTo(mx - 5 * ux - 5 * uy, my - 5 * uy + 5 * ux);
    ctx.lineTo(mx - 5 * ux + 5 * uy, my - 5 * uy - 5 * ux);
    ctx.closePath(); ctx.fill();
  }
  function niceStep(x) {
    const p = Math.pow(10, Math.floor(Math.log10(x))), m = x / p;
    return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
  }
  function fmtNum(v) {
    const s = Math.abs(v) >= 1000 || (Math.abs(v) < 0.01 && v !== 0) ? v.toExponential(1) : +v.toPrecision(6) + "";
    return s;
  }

  View.prototype.draw = function () {
    const ctx = this.ctx, run = this.run, st = this.state, k = st.row, [a, b] = this.axes;
    const show = st.show;
    ctx.clearRect(0, 0, this.w, this.h);
    ctx.fillStyle = "#ffffff"; ctx.fillRect(0, 0, this.w, this.h);
    if (show.grid) this.drawGrid();
    // obstacles (they are 2-D polygons in the x-y plane)
    if (a === 0 && b === 1) {
      for (const ob of run.geometry.obstacles) {
        if (!ob.length) continue;
        ctx.beginPath();
        ob.forEach((p, j) => { const [x, y] = this.toScreen(p[0], p[1]); j ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
        if (ob.length > 2) {
          ctx.closePath(); ctx.fillStyle = "#b0bec5"; ctx.fill();
          ctx.strokeStyle = "#546e7a"; ctx.lineWidth = 1.5; ctx.stroke();
        } else { ctx.strokeStyle = "#455a64"; ctx.lineWidth = 3; ctx.stroke(); }
      }
    }
    // 3-D obstacles, projected on this view's axes: spheres as discs, boxes as rectangles
    for (const so of run.geometry.solids || []) {
      ctx.fillStyle = "#b0bec5"; ctx.strokeStyle = "#546e7a"; ctx.lineWidth = 1.5;
      ctx.beginPath();
      if (so.kind === "sphere") {
        const [x, y] = this.toScreen(so.center[a], so.center[b]);
        ctx.arc(x, y, so.radius * this.scale, 0, 2 * Math.PI);
      } else {
        const [x0, y0] = this.toScreen(so.min[a], so.max[b]), [x1, y1] = this.toScreen(so.max[a], so.min[b]);
        ctx.rect(x0, y0, x1 - x0, y1 - y0);
      }
      ctx.fill(); ctx.stroke();
    }
    // trails: the last trailSeconds of each path, at most ~400 points each
    if (show.trails) {
      const t0 = run.t(k) - st.trailSeconds, k0 = isFinite(t0) ? run.rowAt(t0) : 0;
      const stepRows = Math.max(1, Math.ceil((k - k0) / 400));
      ctx.lineWidth = 1.2;
      for (let i = 0; i < run.n; i++) {
        ctx.beginPath();
        let first = true;
        for (let q = k0; q <= k; q += stepRows) {
          const [x, y] = this.toScreen(run.pos(q, i, a), run.pos(q, i, b));
          if (first) { ctx.moveTo(x, y); first = false; } else ctx.lineTo(x, y);
        }
        const [x, y] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
        ctx.lineTo(x, y);
        ctx.strokeStyle = rgb(st.colors[i], 0.45); ctx.stroke();
      }
    }
    const formation = run.raw.formation;
    const L = formation ? this.toScreen(run.leader(k, a), run.leader(k, b)) : null;
    // communication graph
    if (show.edges && formation) {
      ctx.strokeStyle = "rgba(69, 90, 100, 0.75)"; ctx.lineWidth = 1;
      ctx.setLineDash([]);
      ctx.beginPath();
      for (const [i, j] of run.geometry.edges) {
        const [x1, y1] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
        const [x2, y2] = this.toScreen(run.pos(k, j, a), run.pos(k, j, b));
        ctx.moveTo(x1, y1); ctx.lineTo(x2, y2);
      }
      ctx.stroke();
      // directed graphs: edge [j, i] means "j sends to i"; an arrowhead half-way shows it
      ctx.fillStyle = "rgba(69, 90, 100, 0.9)";
      if (run.geometry.directed) {
        for (const [i, j] of run.geometry.edges) {
          arrowHead(ctx, this.toScreen(run.pos(k, i, a), run.pos(k, i, b)),
            this.toScreen(run.pos(k, j, a), run.pos(k, j, b)));
        }
      }
      ctx.setLineDash([4, 4]); ctx.beginPath();
      for (const i of run.geometry.leader_links) {
        const [x1, y1] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
        ctx.moveTo(L[0], L[1]); ctx.lineTo(x1, y1);
      }
      ctx.stroke(); ctx.setLineDash([]);
      for (const i of run.geometry.leader_links) {  // the leader only sends
        arrowHead(ctx, L, this.toScreen(run.pos(k, i, a), run.pos(k, i, b)));
      }
    }
    // formation slots (goals): dashed circles of the agent's size, a thin line to the agent
    if (show.slots) {
      ctx.lineWidth = 1;
      for (let i = 0; i < run.n; i++) {
        const [sx, sy] = this.toScreen(run.slot(k, i, a), run.slot(k, i, b));
        const [x, y] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
        const r = Math.max(run.radius[i] * this.scale, 2);
        ctx.strokeStyle = rgb(st.colors[i], 0.8);
        ctx.setLineDash([3, 3]);
        ctx.beginPath(); ctx.arc(sx, sy, r, 0, 2 * Math.PI); ctx.stroke();
        ctx.setLineDash([1, 3]);
        ctx.beginPath(); ctx.moveTo(sx, sy); ctx.lineTo(x, y); ctx.stroke();
      }
      ctx.setLineDash([]);
    }
    // highlighted agents (an event's): a dashed ring, under the discs so none is covered
    for (const i of st.highlight) {
      const [x, y] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
      const r = run.radius[i] * this.scale;
      ctx.strokeStyle = "#d32f2f"; ctx.lineWidth = 2; ctx.setLineDash([5, 3]);
      ctx.beginPath(); ctx.arc(x, y, r + 5, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
    }
    // agents: opaque discs to scale (radius in metres x pixels per metre); in 3-D the nearer
    // ones on top (top view: higher z; side view x-z, seen from -y: smaller y)
    for (const i of this.depthOrder(k)) {
      const [x, y] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
      const r = run.radius[i] * this.scale;
      ctx.beginPath(); ctx.arc(x, y, Math.max(r, 0.75), 0, 2 * Math.PI);
      ctx.fillStyle = rgb(st.colors[i]); ctx.fill();
      if (r > 3) { ctx.strokeStyle = rgb(darker(st.colors[i])); ctx.lineWidth = 1; ctx.stroke(); }
    }
    // agents that overlap another one at this row (a collision): a red rim on top
    ctx.strokeStyle = OVERLAP_RED; ctx.lineWidth = 2.5;
    for (const i of run.overlapping(k)) {
      const [x, y] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
      ctx.beginPath(); ctx.arc(x, y, Math.max(run.radius[i] * this.scale, 1.5), 0, 2 * Math.PI); ctx.stroke();
    }
    // ids beside the discs (not on them: the centre pixel keeps the agent's colour)
    if (show.ids && (run.n <= 40 || this.scale * run.radius[0] >= 6)) {
      ctx.font = "12px system-ui, sans-serif"; ctx.textBaseline = "bottom";
      for (let i = 0; i < run.n; i++) {
        const [x, y] = this.toScreen(run.pos(k, i, a), run.pos(k, i, b));
        const off = run.radius[i] * this.scale * 0.72 + 1;
        ctx.fillStyle = rgb(darker(st.colors[i]));
        ctx.fillText(String(i + 1), x + off, y - off);
      }
    }
    // the (virtual) leader, on top: a hollow diamond of fixed size (it has no body)
    if (formation && show.leader) {
      ctx.beginPath();
      ctx.moveTo(L[0], L[1] - 7); ctx.lineTo(L[0] + 6, L[1]); ctx.lineTo(L[0], L[1] + 7); ctx.lineTo(L[0] - 6, L[1]);
      ctx.closePath();
      ctx.strokeStyle = "#fff"; ctx.lineWidth = 4; ctx.stroke();
      ctx.strokeStyle = "#111"; ctx.lineWidth = 2; ctx.stroke();
      ctx.font = "bold 11px system-ui, sans-serif"; ctx.textBaseline = "middle"; ctx.fillStyle = "#111";
      ctx.fillText("leader", L[0] + 9, L[1]);
    }
    this.drawScaleBar();
  };
  View.prototype.depthOrder = function (k) {
    const run = this.run, order = [...Array(run.n).keys()];
    if (run.dim !== 3) return order;
    const depth = 3 - this.axes[0] - this.axes[1], sign = depth === 2 ? 1 : -1;
    return order.sort((i, j) => sign * (run.pos(k, i, depth) - run.pos(k, j, depth)) || i - j);
  };
  View.prototype.drawGrid = function () {
    const ctx = this.ctx, step = niceStep(90 / this.scale);
    const [x0, y1] = this.toWorld(0, 0), [x1, y0] = this.toWorld(this.w, this.h);
    ctx.lineWidth = 1; ctx.strokeStyle = "#eef1f3"; ctx.fillStyle = "#90a4ae";
    ctx.font = "10px system-ui, sans-serif"; ctx.textBaseline = "top";
    ctx.beginPath();
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const [sx] = this.toScreen(x, 0); ctx.moveTo(Math.round(sx) + 0.5, 0); ctx.lineTo(Math.round(sx) + 0.5, this.h);
      ctx.fillText(fmtNum(x), sx + 2, 2);
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const [, sy] = this.toScreen(0, y); ctx.moveTo(0, Math.round(sy) + 0.5); ctx.lineTo(this.w, Math.round(sy) + 0.5);
      ctx.fillText(fmtNum(y), 2, sy + 2);
    }
    ctx.stroke();
  };
  View.prototype.drawScaleBar = function () {
    const ctx = this.ctx, len = niceStep(120 / this.scale), px = len * this.scale;
    const x = 14, y = this.h - 14;
    ctx.strokeStyle = "#263238"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(x, y - 4); ctx.lineTo(x, y); ctx.lineTo(x + px, y); ctx.lineTo(x + px, y - 4); ctx.stroke();
    ctx.fillStyle = "#263238"; ctx.font = "11px system-ui, sans-serif"; ctx.textBaseline = "bottom";
    ctx.fillText(`${fmtNum(len)} m  (${AXIS_NAMES[this.axes[0]]}-${AXIS_NAMES[this.axes[1]]})`, x + 4, y - 5);
  };

  // ------------------------------------------------------------------ 3. chart
  function Chart(canvas, run, state) {
    this.canvas = canvas; this.run = run; this.state = state;
    this.ctx = canvas.getContext("2d");
    canvas.addEventListener("click", (e) => {
      const r = contentBox(canvas), t = this.timeAt(e.clientX - r.left);
      state.setTime(t);
    });
    canvas.addEventListener("mousemove", (e) => {
      const r = contentBox(canvas);
      canvas.title = `click to jump to t = ${run.formatTime(this.timeAt(e.clientX - r.left))} s`;
    });
  }
  Chart.prototype.resize = function () {
    const dpr = window.devicePixelRatio || 1, r = contentBox(this.canvas);
    this.w = Math.max(1, r.width); this.h = Math.max(1, r.height);
    this.canvas.width = Math.round(this.w * dpr); this.canvas.height = Math.round(this.h * dpr);
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.left = 58; this.right = this.w - 12;
    const gap = 16, top = 8, bottom = this.h - 20;
    const ph = (bottom - top - gap) / 2;
    this.panels = [{ y0: top, y1: top + ph }, { y0: top + ph + gap, y1: bottom }];
  };
  Chart.prototype.x = function (t) {
    const run = this.run, t0 = run.t(0), t1 = run.t(run.T - 1);
    return this.left + (t - t0) / Math.max(t1 - t0, 1e-12) * (this.right - this.left);
  };
  Chart.prototype.timeAt = function (px) {
    const run = this.run, t0 = run.t(0), t1 = run.t(run.T - 1);
    const f = Math.min(Math.max((px - this.left) / (this.right - this.left), 0), 1);
    return t0 + f * (t1 - t0);
  };
  Chart.prototype.series = function (ctx, p, values, lo, hi, color, width) {
    const run = this.run, y = (v) => p.y1 - (v - lo) / Math.max(hi - lo, 1e-12) * (p.y1 - p.y0);
    const stepRows = Math.max(1, Math.floor(run.T / (2 * (this.right - this.left))));
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.beginPath();
    let started = false;
    for (let k = 0; k < run.T; k += stepRows) {
      // min (or max) over the rows one pixel column stands for
      let v = values[k];
      for (let q = k + 1; q < Math.min(k + stepRows, run.T); q++) v = this.reduce(v, values[q]);
      if (!isFinite(v)) continue;
      const X = this.x(run.t(k)), Y = y(Math.min(Math.max(v, lo), hi));
      if (!started) { ctx.moveTo(X, Y); started = true; } else ctx.lineTo(X, Y);
    }
    ctx.stroke();
    return y;
  };
  Chart.prototype.draw = function () {
    const ctx = this.ctx, run = this.run, st = this.state;
    ctx.clearRect(0, 0, this.w, this.h);
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, this.w, this.h);
    const range = (v) => {
      let lo = Infinity, hi = -Infinity;
      for (let k = 0; k < v.length; k++) if (isFinite(v[k])) { lo = Math.min(lo, v[k]); hi = Math.max(hi, v[k]); }
      if (!isFinite(lo)) { lo = 0; hi = 1; }
      return [lo, hi];
    };
    const [c0, c1] = range(run.clearance);
    const [, e1] = range(run.errorMax);
    const cl = [Math.min(0, c0), Math.max(c1, 1e-6) * 1.05], el = [0, Math.max(e1, 1e-6) * 1.05];
    const p0 = this.panels[0], p1 = this.panels[1];
    ctx.font = "10px system-ui, sans-serif"; ctx.textBaseline = "middle";
    // formation changes: vertical lines through both panels
    for (const e of run.events) {
      if (e.kind !== "change") continue;
      const X = this.x(e.t);
      ctx.strokeStyle = "#90a4ae"; ctx.setLineDash([4, 3]); ctx.lineWidth = 1;
      ctx.beginPath(); ctx.moveTo(X, p0.y0); ctx.lineTo(X, p1.y1); ctx.stroke(); ctx.setLineDash([]);
    }
    // collisions (red bands, top) and deadlock episodes (orange bars, bottom)
    for (const e of run.events) {
      if (e.kind === "collision") {
        const X0 = this.x(e.t), X1 = Math.max(this.x(e.t_end), X0 + 2);
        ctx.fillStyle = "rgba(211, 47, 47, 0.25)"; ctx.fillRect(X0, p0.y0, X1 - X0, p0.y1 - p0.y0);
      } else if (e.kind === "deadlock") {
        const X0 = this.x(e.t), X1 = Math.max(this.x(e.t_end), X0 + 2);
        ctx.fillStyle = "rgba(239, 108, 0, 0.25)"; ctx.fillRect(X0, p1.y0, X1 - X0, p1.y1 - p1.y0);
      }
    }
    this.axes(ctx, p0, cl, "min clearance (m)");
    this.axes(ctx, p1, el, run.raw.formation ? "formation error (m)" : "distance to goal (m)");
    this.reduce = Math.min;
    const yc = this.series(ctx, p0, run.clearance, cl[0], cl[1], "#1565c0", 1.4);
    if (cl[0] < 0) {
      ctx.strokeStyle = "#d32f2f"; ctx.setLineDash([3, 3]); ctx.beginPath();
      ctx.moveTo(this.left, yc(0)); ctx.lineTo(this.right, yc(0)); ctx.stroke(); ctx.setLineDash([]);
    }
    this.reduce = Math.max;
    this.series(ctx, p1, run.errorRms, el[0], el[1], "rgba(46, 125, 50, 0.55)", 1);
    this.series(ctx, p1, run.errorMax, el[0], el[1], "#2e7d32", 1.4);
    ctx.fillStyle = "#2e7d32"; ctx.textBaseline = "top";
    ctx.fillText("max over agents", this.right - 150, p1.y0 + 1);
    ctx.fillStyle = "rgba(46, 125, 50, 0.7)"; ctx.fillText("rms", this.right - 60, p1.y0 + 1);
    // the closest approach: a red triangle on the clearance curve
    for (const e of run.events) {
      if (e.kind !== "closest") continue;
      const X = this.x(e.t), Y = yc(Math.min(Math.max(e.value, cl[0]), cl[1]));
      ctx.fillStyle = "#d32f2f"; ctx.beginPath();
      ctx.moveTo(X, Y); ctx.lineTo(X - 5, Y - 9); ctx.lineTo(X + 5, Y - 9); ctx.closePath(); ctx.fill();
    }
    // time axis
    const t0 = run.t(0), t1 = run.t(run.T - 1), step = niceStep((t1 - t0) / 10 || 1);
    ctx.fillStyle = "#546e7a"; ctx.textBaseline = "top";
    for (let t = Math.ceil(t0 / step) * step; t <= t1 + 1e-9; t += step) {
      ctx.fillText(fmtNum(t), this.x(t) - 8, p1.y1 + 4);
    }
    ctx.fillText("t (s)", 4, p1.y1 + 4);
    // the cursor that follows the slider
    const X = this.x(run.t(st.row));
    ctx.strokeStyle = "#263238"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(X, p0.y0); ctx.lineTo(X, p1.y1); ctx.stroke();
  };
  Chart.prototype.axes = function (ctx, p, [lo, hi], label) {
    ctx.strokeStyle = "#cfd8dc"; ctx.lineWidth = 1;
    ctx.strokeRect(this.left, p.y0, this.right - this.left, p.y1 - p.y0);
    ctx.fillStyle = "#546e7a"; ctx.textBaseline = "middle";
    ctx.fillText(fmtNum(hi), 4, p.y0 + 5); ctx.fillText(fmtNum(lo), 4, p.y1 - 5);
    ctx.fillStyle = "#263238"; ctx.textBaseline = "top"; ctx.fillText(label, this.left + 4, p.y0 + 1);
  };

  // ------------------------------------------------------------------ page
  const raw = JSON.parse(document.getElementById("orcaform-data").textContent);
  const run = new Run(raw);
  const $ = (id) => document.getElementById(id);
  const slider = $("time"), label = $("time-label"), playBtn = $("play"), speedSel = $("speed");

  const state = {
    row: 0, playing: false, simTime: run.t(0), speed: 1,
    show: { edges: true, slots: true, trails: true, ids: true, grid: true, leader: true },
    trailSeconds: 30, highlight: [], colors: agentColors(run.n),
  };
  const views = [];
  const viewBox = $("views");
  if (run.dim === 3) {
    views.push(new View(viewBox, run, [0, 1], "top view (x-y)", state));
    views.push(new View(viewBox, run, [0, 2], "side view (x-z)", state));
  } else {
    views.push(new View(viewBox, run, [0, 1], "", state));
  }
  const chart = new Chart($("chart"), run, state);

  let frame = 0;
  state.redraw = function () {
    if (frame) return;
    frame = requestAnimationFrame(() => { frame = 0; drawNow(); });
  };
  function drawNow() {
    for (const v of views) v.draw();
    chart.draw();
    label.textContent = `t = ${run.formatTime(run.t(state.row))} s`;
    const k = state.row, c = run.clearance[k];
    $("readout").textContent = `row ${k + 1} of ${run.T}   ·   min clearance ${isFinite(c) ? c.toPrecision(4) : "-"} m` +
      `   ·   ${raw.formation ? "formation error" : "distance to goal"}: max ${run.errorMax[k].toPrecision(4)} m, rms ${run.errorRms[k].toPrecision(4)} m`;
  }
  function setRow(k, fromSlider) {
    state.row = Math.min(Math.max(k, 0), run.T - 1);
    if (!fromSlider) slider.value = String(run.t(state.row));
    if (!state.playing) state.simTime = run.t(state.row);
    drawNow();
  }
  state.setTime = function (t) { state.simTime = t; setRow(run.rowAt(t)); };

  slider.min = String(run.t(0)); slider.max = String(run.t(run.T - 1));
  const onSlider = () => { state.simTime = +slider.value; setRow(run.rowAt(+slider.value), true); };
  slider.addEventListener("input", onSlider);
  slider.addEventListener("change", onSlider);

  // playback speed: simulated seconds per real second; the default plays the run in ~40 s
  const speeds = [0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 50, 100];
  const duration = run.t(run.T - 1) - run.t(0);
  let def = speeds[0];
  for (const s of speeds) if (s <= Math.max(duration / 40, 0.1)) def = s;
  for (const s of speeds) {
    const o = document.createElement("option");
    o.value = String(s); o.textContent = `${s}\u00d7`; if (s === def) o.selected = true;
    speedSel.appendChild(o);
  }
  state.speed = def;
  speedSel.addEventListener("change", () => { state.speed = +speedSel.value; });

  let lastTick = 0;
  function tick(now) {
    if (!state.playing) return;
    const dt = lastTick ? (now - lastTick) / 1000 : 0;
    lastTick = now;
    state.simTime += dt * state.speed;
    const end = run.t(run.T - 1);
    if (state.simTime >= end) { state.simTime = end; setRow(run.T - 1); setPlaying(false); return; }
    setRow(run.rowAt(state.simTime));
    requestAnimationFrame(tick);
  }
  function setPlaying(on) {
    state.playing = on;
    playBtn.innerHTML = on ? "&#10074;&#10074; Pause" : "&#9654; Play";
    playBtn.setAttribute("aria-pressed", on ? "true" : "false");
    if (on) {
      if (state.row >= run.T - 1) setRow(0);
      state.simTime = run.t(state.row);
      lastTick = 0; requestAnimationFrame(tick);
    }
  }
  playBtn.addEventListener("click", () => setPlaying(!state.playing));
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" && e.target.type !== "checkbox" || e.target.tagName === "SELECT") return;
    if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
    else if (e.key === "ArrowRight") setRow(state.row + 1);
    else if (e.key === "ArrowLeft") setRow(state.row - 1);
  });

  for (const name of ["edges", "slots", "trails", "ids", "grid", "leader"]) {
    const box = $("show-" + name);
    box.addEventListener("change", () => { state.show[name] = box.checked; drawNow(); });
  }
  if (!raw.formation) { $("show-edges").parentElement.hidden = true; $("show-leader").parentElement.hidden = true; }
  $("trail-length").addEventListener("change", (e) => {
    state.trailSeconds = e.target.value === "inf" ? Infinity : +e.target.value;
    drawNow();
  });
  $("fit").addEventListener("click", () => { for (const v of views) v.fit(); drawNow(); });
  $("follow").addEventListener("click", () => {
    const all = [...Array(run.n).keys()];
    for (const v of views) v.focus(all, state.row, 0.85);
    drawNow();
  });

  // hover: id, speed and error of the agent under the cursor
  const tip = $("tooltip");
  state.hover = function (view, e) {
    if (!view) { tip.hidden = true; return; }
    const r = contentBox(view.canvas);
    const i = view.agentAt(state.row, e.clientX - r.left, e.clientY - r.top);
    if (i < 0) { tip.hidden = true; return; }
    const k = state.row;
    tip.textContent = `agent ${i + 1}\nspeed ${run.speed(k, i).toFixed(3)} m/s\n` +
      `${raw.formation ? "error" : "to goal"} ${run.error(k, i).toFixed(3)} m`;
    tip.style.left = `${e.clientX + 14}px`; tip.style.top = `${e.clientY + 12}px`;
    tip.hidden = false;
  };

  // ------------------------------------------------------------------ side panel
  const M = raw.metrics;
  const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
  // like Python's "%.4g": exponent form below 1e-4 and from 10^digits on, no trailing zeros
  const gnum = (v, digits) => {
    if (v === 0 || !isFinite(v)) return String(v);
    const e = Math.floor(Math.log10(Math.abs(v)));
    if (e < -4 || e >= digits) {
      const [m, x] = v.toExponential(digits - 1).split("e");
      return `${+m}e${x[0] === "-" ? "-" : "+"}${x.replace(/^[+-]/, "").padStart(2, "0")}`;
    }
    return String(+v.toPrecision(digits));
  };
  const g = (v, unit, digits) => v === null || v === undefined ? "never" : `${gnum(+v, digits || 4)}${unit || ""}`;
  function fillTable(el, rows) {
    el.innerHTML = rows.map(([k, v, cls]) => `<tr><td>${esc(k)}</td><td${cls ? ` class="${cls}"` : ""}>${esc(v)}</td></tr>`).join("");
  }
  $("title").textContent = raw.name;
  $("subtitle").textContent = raw.description;
  fillTable($("run-table"), [
    ["agents", `${raw.n}` + (run.dim === 3 ? " (3-D)" : "")],
    ["kind", raw.formation ? "formation (virtual leader)" : "goals (pure ORCA)"],
    ["collision avoidance", raw.collision_avoidance ? "ORCA on" : "OFF"],
    ["dt", `${raw.dt} s`],
    ["duration", `${M.duration !== undefined ? M.duration : run.t(run.T - 1)} s`],
    ["rows shown", `${run.T} of ${raw.T_recorded} recorded`],
    ["seed", M.seed === undefined ? "-" : String(M.seed)],
  ]);
  const idList = (ids) => ids.length > 12 ? `${ids.slice(0, 12).join(", ")} ... (${ids.length} in all)` : ids.join(", ");
  const mrows = [];
  if (M.min_clearance !== undefined) {
    mrows.push(["min clearance", M.min_clearance === null ? "-" :
      `${g(M.min_clearance, " m")} at t = ${M.min_clearance_time} s (agents ${(M.min_clearance_pair || []).join(" & ")})`,
      M.min_clearance !== null && M.min_clearance < 0 ? "bad" : "good"]);
  }
  if (M.collisions !== undefined) {
    mrows.push(["collisions", `${M.collisions} pair-rows` + (M.collisions ? `, first at t = ${M.first_collision_time} s` : ""),
      M.collisions ? "bad" : "good"]);
  }
  if (M.min_obstacle_clearance !== undefined && M.min_obstacle_clearance !== null) {
    mrows.push(["obstacle clearance", `${g(M.min_obstacle_clearance, " m")}, ${M.obstacle_collisions} agent-rows inside`,
      M.obstacle_collisions ? "bad" : ""]);
  }
  if (M.formation_error_max !== undefined) {
    mrows.push([raw.formation ? "formation error (end)" : "distance to goal (end)",
      `max ${g(M.formation_error_max, " m", 3)}, rms ${g(M.formation_error_rms, " m", 3)}`]);
  }
  if (M.settle_times) mrows.push(["settle time" + (M.settle_times.length > 1 ? "s" : ""), M.settle_times.map((s) => g(s, " s")).join(", ") + ` (tolerance ${M.settle_tolerance} m)`]);
  if (M.path_length_max !== undefined) mrows.push(["path length", `max ${g(M.path_length_max, " m")}, mean ${g(M.path_length_mean, " m")}`]);
  if (M.peak_speed !== undefined) mrows.push(["peak speed", g(M.peak_speed, " m/s")]);
  if (M.peak_acceleration !== undefined) mrows.push(["peak acceleration", g(M.peak_acceleration, " m/s\u00b2")]);
  if (M.deadlock !== undefined) {
    mrows.push(["deadlock", M.deadlock ? `yes: agents ${idList(M.deadlock_agents)} from t = ${M.deadlock_first_time} s` : "no",
      M.deadlock ? "bad" : "good"]);
  }
  if (M.wall_time !== undefined) mrows.push(["wall time", g(M.wall_time, " s", 3)]);
  fillTable($("metrics-table"), mrows);
  fillTable($("params-table"), raw.params);

  // the decimation note: what was left out, never silently
  const dec = raw.decimation;
  if (dec.kept < dec.recorded) {
    const note = document.createElement("div");
    note.className = "note"; note.id = "decimation-note";
    note.textContent = `Long run: showing ${dec.kept} of ${dec.recorded} recorded rows (every ` +
      `${dec.stride}th, plus the rows of every event) to keep this file under ` +
      `${Math.round(dec.max_bytes / 1e6)} MB. The closest approach, collisions, deadlock episodes ` +
      `and formation changes are exact rows; the chart shows the minimum clearance and largest ` +
      `error over the rows left out.`;
    $("note-box").appendChild(note);
  }

  // events: buttons that jump there (and frame the agents involved)
  const evBox = $("events");
  const describe = (e) => {
    const t = run.formatTime(e.t);
    if (e.kind === "closest") return `closest approach: agents ${e.agents.map((i) => i + 1).join(" & ")}, clearance ${g(e.value, " m")} at t = ${t} s`;
    if (e.kind === "collision") return `collision: t = ${t} to ${run.formatTime(e.t_end)} s, clearance ${g(e.value, " m")}`;
    if (e.kind === "deadlock") return `deadlock: agent ${e.agents[0] + 1} stuck from t = ${t} to ${run.formatTime(e.t_end)} s`;
    return `formation change at t = ${t} s`;
  };
  const jump = function (e) {
    state.highlight = e.agents || [];
    if (e.agents && e.agents.length) {
      for (const v of views) v.focus(e.kind === "deadlock" ? [...Array(run.n).keys()] : e.agents, e.row, e.kind === "deadlock" ? 0.85 : 0.3);
    }
    setRow(e.row);
  };
  // the closest approach, the first collision, the deadlock episodes (the first jam first),
  // the formation changes, then the other collisions (there can be hundreds)
  const firstCollision = run.events.find((e) => e.kind === "collision");
  const rank = (e) => e.kind === "closest" ? 0 : e === firstCollision ? 1
    : ({ deadlock: 2, change: 3, collision: 4 })[e.kind];
  const sorted = run.events.slice().sort((p, q) => rank(p) - rank(q) || p.t - q.t);
  for (const e of sorted) {
    const b = document.createElement("button");
    b.type = "button"; b.className = e.kind; b.textContent = describe(e);
    b.dataset.kind = e.kind; b.dataset.row = String(e.row);
    b.addEventListener("click", () => jump(e));
    evBox.appendChild(b);
  }
  const shownColl = run.events.filter((e) => e.kind === "collision").length;
  const shownDl = run.events.filter((e) => e.kind === "deadlock").length;
  if (raw.n_collision_runs > shownColl || raw.n_deadlock_episodes > shownDl) {
    const d = document.createElement("div");
    d.className = "more";
    d.textContent = `(${raw.n_collision_runs} collision stretches and ${raw.n_deadlock_episodes} deadlock episodes in all; the first ${shownColl} and ${shownDl} are listed)`;
    evBox.appendChild(d);
  }
  if (!sorted.length) evBox.textContent = "none (no collision, no deadlock)";

  function layout() { for (const v of views) v.resize(); chart.resize(); drawNow(); }
  window.addEventListener("resize", layout);
  layout();

  // ------------------------------------------------------------------ hook for tests
  // Ids are 1-based (as in metrics.json); screen coordinates are CSS pixels of the viewport.
  window.orcaformViewer = {
    run,
    time: () => run.t(state.row),
    row: () => state.row,
    playing: () => state.playing,
    setTime: (t) => state.setTime(t),
    focus: (ids, span) => { for (const v of views) v.focus(ids.map((i) => i - 1), state.row, span); drawNow(); },
    fit: () => { for (const v of views) v.fit(); drawNow(); },
    position: (id) => Array.from({ length: run.dim }, (_, a) => run.pos(state.row, id - 1, a)),
    worldOnScreen: (point, viewIndex) => {
      const v = views[viewIndex || 0], r = contentBox(v.canvas);
      const [x, y] = v.toScreen(point[v.axes[0]], point[v.axes[1]]);
      return { x: r.left + x, y: r.top + y };
    },
    agentOnScreen: (id, viewIndex) => {
      const v = views[viewIndex || 0], i = id - 1, r = contentBox(v.canvas);
      const [x, y] = v.toScreen(run.pos(state.row, i, v.axes[0]), run.pos(state.row, i, v.axes[1]));
      return { x: r.left + x, y: r.top + y, r: run.radius[i] * v.scale, scale: v.scale, color: state.colors[i].slice() };
    },
  };
  document.body.dataset.ready = "1";
})();
