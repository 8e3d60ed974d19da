// Swarm GCS map: live frames over a WebSocket, or a recorded run played locally.
// Plain JS + SVG, no library and nothing fetched from outside the GCS (tiles only when the
// operator named a tile URL). window.gcs exposes what the page shows, for tests and tinkering.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const TRAIL = 240; // positions kept per drone
const FLAG = { ARMED: 1, FILTER: 2, HARD: 4, FAILSAFE: 8, LOST: 16 };

const gcs = (window.gcs = {
  scene: null,
  mode: null,
  connected: false,
  frames: 0,
  panels: {},
  last: {}, // method -> [{sysid, x, y, z}] as last drawn
  maxYieldArrows: 0,
  yieldFrames: 0,
  yieldsSeen: {}, // method -> most arrows drawn at once
  phases: {}, // method -> each drone's state as last drawn
  lastControl: null,
  replay: null,
  t: 0,
  tEnd: 0,
});

function el(tag, attrs, parent) {
  const node = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

function html(tag, attrs, parent, text) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  if (text !== undefined) node.textContent = text;
  if (parent) parent.appendChild(node);
  return node;
}

function fmt(x, digits) {
  return x === null || x === undefined || Number.isNaN(x) ? "-" : Number(x).toFixed(digits);
}

function colour(place, n) {
  const hue = n > 1 ? (240 * place) / (n - 1) : 0;
  return `hsl(${hue.toFixed(0)}, 75%, 52%)`;
}

function rankPlaces(scene) {
  // each vehicle's place by mission rank (ties by order): the routes' colours, the replay's order
  const ranks = scene.vehicles.map((v) => v.rank);
  const order = [...ranks.keys()].sort((a, b) => ranks[a] - ranks[b] || a - b);
  const place = new Array(ranks.length);
  order.forEach((i, k) => { place[i] = k; });
  return place;
}

function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

function setStatus(text) {
  document.getElementById("status").textContent = text;
}

// ---------------------------------------------------------------- one method's views
class Panel {
  constructor(scene, method, container) {
    this.scene = scene;
    this.method = method;
    this.n = scene.vehicles.length;
    this.trails = scene.vehicles.map(() => []);
    this.root = html("section", { class: "panel", "data-method": method }, container);
    html("h2", {}, this.root, `${scene.name} — ${method}${scene.mode === "replay" ? " (replay)" : ""}`);
    this.line = html("div", { class: "swarm-line" }, this.root, "waiting for telemetry");
    this.bounds();
    this.top = el("svg", { class: "top", width: this.W, height: this.H }, this.root);
    this.side = el("svg", { class: "side", width: this.W, height: this.SH }, this.root);
    this.buildTop();
    this.buildSide();
    this.buildTable();
  }

  bounds() {
    const pts = [];
    for (const v of this.scene.vehicles)
      for (let k = 0; k < v.route.length; k += 3) pts.push(v.route.slice(k, k + 3));
    const f = this.scene.fence;
    if (f) pts.push(f[0], f[1]);
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]), zs = pts.map((p) => p[2]);
    const pad = (lo, hi) => Math.max(0.5, 0.08 * (hi - lo));
    let [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
    const px = pad(x0, x1), py = pad(y0, y1);
    [x0, x1, y0, y1] = [x0 - px, x1 + px, y0 - py, y1 + py];
    this.W = 560;
    this.scale = Math.min(this.W / (x1 - x0), 520 / (y1 - y0));
    this.H = Math.ceil((y1 - y0) * this.scale);
    this.W = Math.ceil((x1 - x0) * this.scale);
    if (this.W < 320) { // a tall, narrow scene: keep the page readable
      this.scale *= 320 / this.W;
      this.W = 320;
      this.H = Math.ceil((y1 - y0) * this.scale);
    }
    this.x0 = x0; this.x1 = x1; this.y0 = y0; this.y1 = y1;
    let z0 = Math.min(0, ...zs), z1 = Math.max(...zs);
    z1 += Math.max(0.3, 0.15 * (z1 - z0));
    this.z0 = z0; this.z1 = z1;
    this.SH = 150;
    this.zscale = (this.SH - 20) / (z1 - z0);
  }

  sx(x) { return (x - this.x0) * this.scale; }
  sy(y) { return (this.y1 - y) * this.scale; }
  sz(z) { return this.SH - 10 - (z - this.z0) * this.zscale; }

  buildTop() {
    const svg = this.top;
    const defs = el("defs", {}, svg);
    const marker = el("marker", { id: `arrow-${this.method}`, viewBox: "0 0 10 10", refX: 9, refY: 5,
      markerWidth: 7, markerHeight: 7, orient: "auto-start-reverse" }, defs);
    el("path", { d: "M0,0 L10,5 L0,10 z", fill: "#c0392b" }, marker);
    this.tiles = el("g", { class: "tiles" }, svg);
    const grid = el("g", { class: "grid" }, svg);
    const step = niceStep(36 / this.scale);
    for (let x = Math.ceil(this.x0 / step) * step; x <= this.x1; x += step) {
      const X = this.sx(x);
      el("line", { x1: X, y1: 0, x2: X, y2: this.H, class: Math.abs(x) < 1e-9 ? "axis" : "" }, grid);
      el("text", { x: X + 2, y: this.H - 3 }, grid).textContent = `${+x.toFixed(2)}`;
    }
    for (let y = Math.ceil(this.y0 / step) * step; y <= this.y1; y += step) {
      const Y = this.sy(y);
      el("line", { x1: 0, y1: Y, x2: this.W, y2: Y, class: Math.abs(y) < 1e-9 ? "axis" : "" }, grid);
      el("text", { x: 2, y: Y - 2 }, grid).textContent = `${+y.toFixed(2)}`;
    }
    el("text", { x: this.W - 4, y: 12, class: "axis-label", "text-anchor": "end" }, svg).textContent =
      `top · grid ${step} m · x east, y north`;
    const f = this.scene.fence;
    if (f) {
      el("rect", { class: "fence", x: this.sx(f[0][0]), y: this.sy(f[1][1]),
        width: (f[1][0] - f[0][0]) * this.scale, height: (f[1][1] - f[0][1]) * this.scale }, svg);
    }
    const routes = el("g", { class: "routes" }, svg);
    const place = rankPlaces(this.scene);
    this.scene.vehicles.forEach((v, i) => {
      const c = colour(place[i], this.n);
      const pts = [];
      for (let k = 0; k < v.route.length; k += 3) pts.push(`${this.sx(v.route[k])},${this.sy(v.route[k + 1])}`);
      el("polyline", { class: "route", points: pts.join(" "), stroke: c, "data-sysid": v.sysid }, routes);
      const k = v.route.length - 3, tx = this.sx(v.route[k]), ty = this.sy(v.route[k + 1]);
      el("path", { class: "target", d: `M${tx - 5},${ty - 5}L${tx + 5},${ty + 5}M${tx - 5},${ty + 5}L${tx + 5},${ty - 5}`,
        stroke: c }, routes);
    });
    this.trailLayer = el("g", { class: "trails" }, svg);
    this.trailLines = this.scene.vehicles.map(() => el("polyline", { class: "trail" }, this.trailLayer));
    this.closest = el("line", { class: "closest", visibility: "hidden" }, svg);
    this.yieldLayer = el("g", { class: "yields" }, svg);
    this.droneLayer = el("g", { class: "drones" }, svg);
    this.drones = this.scene.vehicles.map((v) => {
      const g = el("g", { class: "drone", "data-sysid": v.sysid, visibility: "hidden" }, this.droneLayer);
      el("circle", { class: "hard", r: 15, visibility: "hidden" }, g);
      el("circle", { class: "filter", r: 11, visibility: "hidden" }, g);
      el("line", { class: "vel", x1: 0, y1: 0, x2: 0, y2: 0 }, g);
      el("circle", { class: "body", r: 7 }, g);
      el("text", { x: 9, y: -8 }, g).textContent = v.sysid;
      g.addEventListener("click", () => showDetails(this, v.sysid));
      return g;
    });
    if (this.scene.tiles && this.scene.origin) drawTiles(this);
  }

  buildSide() {
    const svg = this.side;
    const grid = el("g", { class: "grid" }, svg);
    const zstep = niceStep(24 / this.zscale);
    for (let z = Math.ceil(this.z0 / zstep) * zstep; z <= this.z1; z += zstep) {
      const Z = this.sz(z);
      el("line", { x1: 0, y1: Z, x2: this.W, y2: Z, class: Math.abs(z) < 1e-9 ? "axis" : "" }, grid);
      el("text", { x: 2, y: Z - 2 }, grid).textContent = `${+z.toFixed(2)} m`;
    }
    el("text", { x: this.W - 4, y: 12, class: "axis-label", "text-anchor": "end" }, svg).textContent =
      "side · altitude over x";
    const f = this.scene.fence;
    if (f) {
      el("rect", { class: "fence", x: this.sx(f[0][0]), y: this.sz(f[1][2]),
        width: (f[1][0] - f[0][0]) * this.scale, height: (f[1][2] - f[0][2]) * this.zscale }, svg);
    }
    this.sideDots = this.scene.vehicles.map((v) => {
      const g = el("g", { class: "drone", "data-sysid": v.sysid, visibility: "hidden" }, svg);
      el("circle", { class: "body", r: 5 }, g);
      el("text", { x: 7, y: -6 }, g).textContent = v.sysid;
      return g;
    });
  }

  buildTable() {
    const t = html("table", { class: "vehicles" }, this.root);
    const head = html("tr", {}, html("thead", {}, t));
    for (const [name, cls] of [["", "l"], ["id", ""], ["mission", "l"], ["rank", ""], ["state", "l"],
      ["mode", "l"], ["arm", ""], ["bat %", ""], ["link %", ""], ["m/s", ""], ["z m", ""],
      ["gives way to", "l"], ["filter", "l"]]) html("th", { class: cls }, head, name);
    const body = html("tbody", {}, t);
    this.rows = this.scene.vehicles.map((v) => {
      const tr = html("tr", { "data-sysid": v.sysid }, body);
      const cells = [];
      for (let k = 0; k < 13; k++) cells.push(html("td", { class: [0, 2, 4, 5, 11, 12].includes(k) ? "l" : "" }, tr));
      cells[0].appendChild(html("span", { class: "swatch" }));
      cells[1].textContent = v.sysid;
      cells[2].textContent = v.mission;
      tr.addEventListener("click", () => showDetails(this, v.sysid));
      return cells;
    });
  }

  // frame: {t, p, v, b, lq, f, o, ph[], mo[], y, sep, late} (decoded columns; p in metres)
  render(fr) {
    const n = this.n, last = [];
    const sysids = this.scene.vehicles.map((v) => v.sysid);
    for (let i = 0; i < n; i++) {
      const x = fr.p[3 * i], y = fr.p[3 * i + 1], z = fr.p[3 * i + 2];
      const g = this.drones[i], dot = this.sideDots[i];
      if (x === null || y === null) { g.setAttribute("visibility", "hidden"); continue; }
      const X = this.sx(x), Y = this.sy(y);
      g.setAttribute("visibility", "visible");
      g.setAttribute("transform", `translate(${X.toFixed(1)},${Y.toFixed(1)})`);
      g.setAttribute("data-x", x); g.setAttribute("data-y", y); g.setAttribute("data-z", z);
      const c = colour(fr.o[i], n), flags = fr.f[i];
      g.querySelector("circle.body").setAttribute("fill", c);
      g.classList.toggle("lost", !!(flags & FLAG.LOST));
      g.classList.toggle("failsafe", !!(flags & FLAG.FAILSAFE));
      g.querySelector(".filter").setAttribute("visibility", flags & FLAG.FILTER ? "visible" : "hidden");
      g.querySelector(".hard").setAttribute("visibility", flags & FLAG.HARD ? "visible" : "hidden");
      const vx = fr.v[3 * i] || 0, vy = fr.v[3 * i + 1] || 0;
      const vlen = Math.hypot(vx, vy), k = vlen > 1e-3 ? Math.max(12, Math.min(60, 2 * vlen * this.scale)) / vlen : 0;
      const vel = g.querySelector(".vel");
      vel.setAttribute("x2", (vx * k).toFixed(1)); vel.setAttribute("y2", (-vy * k).toFixed(1));
      dot.setAttribute("visibility", "visible");
      dot.setAttribute("transform", `translate(${X.toFixed(1)},${this.sz(z || 0).toFixed(1)})`);
      dot.querySelector("circle").setAttribute("fill", c);
      const trail = this.trails[i];
      const prev = trail[trail.length - 1];
      if (!prev || Math.abs(prev[0] - X) + Math.abs(prev[1] - Y) > 0.5) trail.push([X, Y]);
      if (trail.length > TRAIL) trail.shift();
      this.trailLines[i].setAttribute("points", trail.map((q) => `${q[0].toFixed(1)},${q[1].toFixed(1)}`).join(" "));
      this.trailLines[i].setAttribute("stroke", c);
      last.push({ sysid: sysids[i], x, y, z });
    }
    gcs.last[this.method] = last;
    gcs.phases[this.method] = fr.ph;
    this.drawYields(fr);
    this.drawClosest(fr);
    this.fillTable(fr);
    const sep = fr.sep ? `min separation ${fmt(fr.sep[0], 3)} m (${sysids[fr.sep[1]]}–${sysids[fr.sep[2]]})` : "min separation -";
    this.line.textContent = `t = ${fmt(fr.t, 1)} s · ${sep}` + (fr.late !== undefined ? ` · late ticks ${fr.late}` : "") +
      (this.scene.mode === "replay" ? " · yields are not in a tlog" : "");
  }

  drawYields(fr) {
    this.yieldLayer.replaceChildren();
    let count = 0;
    for (let k = 0; k + 1 < fr.y.length; k += 2) {
      const a = fr.y[k], b = fr.y[k + 1];
      const pa = [fr.p[3 * a], fr.p[3 * a + 1]], pb = [fr.p[3 * b], fr.p[3 * b + 1]];
      if (pa[0] === null || pb[0] === null) continue;
      let [X1, Y1, X2, Y2] = [this.sx(pa[0]), this.sy(pa[1]), this.sx(pb[0]), this.sy(pb[1])];
      const d = Math.hypot(X2 - X1, Y2 - Y1);
      if (d > 20) { // from edge to edge of the two markers
        const ux = (X2 - X1) / d, uy = (Y2 - Y1) / d;
        X1 += 9 * ux; Y1 += 9 * uy; X2 -= 9 * ux; Y2 -= 9 * uy;
      }
      el("line", { class: "yield", x1: X1, y1: Y1, x2: X2, y2: Y2, "marker-end": `url(#arrow-${this.method})`,
        "data-from": this.scene.vehicles[a].sysid, "data-to": this.scene.vehicles[b].sysid }, this.yieldLayer);
      count++;
    }
    if (count) gcs.yieldFrames++;
    gcs.maxYieldArrows = Math.max(gcs.maxYieldArrows, count);
    gcs.yieldsSeen[this.method] = Math.max(gcs.yieldsSeen[this.method] || 0, count);
  }

  drawClosest(fr) {
    if (!fr.sep) { this.closest.setAttribute("visibility", "hidden"); return; }
    const [d, i, j] = fr.sep;
    this.closest.setAttribute("visibility", "visible");
    this.closest.setAttribute("x1", this.sx(fr.p[3 * i])); this.closest.setAttribute("y1", this.sy(fr.p[3 * i + 1]));
    this.closest.setAttribute("x2", this.sx(fr.p[3 * j])); this.closest.setAttribute("y2", this.sy(fr.p[3 * j + 1]));
    this.closest.classList.toggle("unsafe", d < this.scene.safe_m);
  }

  fillTable(fr) {
    const sysids = this.scene.vehicles.map((v) => v.sysid);
    const yields = sysids.map(() => []);
    for (let k = 0; k + 1 < fr.y.length; k += 2) yields[fr.y[k]].push(sysids[fr.y[k + 1]]);
    this.rows.forEach((cells, i) => {
      const flags = fr.f[i], phase = fr.ph[i];
      cells[0].firstChild.style.background = colour(fr.o[i], this.n);
      cells[3].textContent = `${this.scene.vehicles[i].rank} (#${fr.o[i] + 1})`;
      cells[4].replaceChildren();
      if (flags & FLAG.LOST) html("span", { class: "badge lost" }, cells[4], "LOST");
      else if (flags & FLAG.FAILSAFE) html("span", { class: "badge failsafe" }, cells[4], "FAILSAFE");
      cells[4].appendChild(document.createTextNode(flags & (FLAG.LOST | FLAG.FAILSAFE) ? ` ${phase}` : phase));
      cells[5].textContent = fr.mo[i];
      cells[6].textContent = flags & FLAG.ARMED ? "yes" : "no";
      cells[7].textContent = fmt(fr.b[i], 0);
      cells[8].textContent = fmt(fr.lq[i], 0);
      const vx = fr.v[3 * i], vy = fr.v[3 * i + 1], vz = fr.v[3 * i + 2];
      cells[9].textContent = vx === null ? "-" : fmt(Math.hypot(vx, vy, vz || 0), 2);
      cells[10].textContent = fmt(fr.p[3 * i + 2], 2);
      cells[11].textContent = yields[i].join(", ") || "-";
      cells[12].textContent = [flags & FLAG.FILTER ? "filter" : "", flags & FLAG.HARD ? "HARD" : ""].filter(Boolean).join(" ") || "-";
    });
  }
}

// ---------------------------------------------------------------- optional tiles
function drawTiles(panel) {
  // slippy-map tiles under the grid: only when the operator named a tile URL
  const [lat0, lon0] = panel.scene.origin, R = 6378137, rad = Math.PI / 180;
  const toLatLon = (x, y) => [lat0 + y / R / rad, lon0 + x / (R * Math.cos(lat0 * rad)) / rad];
  const mpp = 1 / panel.scale; // metres per pixel wanted
  const z = Math.max(0, Math.min(22, Math.round(Math.log2((2 * Math.PI * R * Math.cos(lat0 * rad)) / (256 * mpp)))));
  const N = Math.pow(2, z);
  const tx = (lon) => ((lon + 180) / 360) * N;
  const ty = (lat) => ((1 - Math.log(Math.tan(lat * rad) + 1 / Math.cos(lat * rad)) / Math.PI) / 2) * N;
  const lonOf = (x) => (x / N) * 360 - 180;
  const latOf = (y) => Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / N))) / rad;
  const [la0, lo0] = toLatLon(panel.x0, panel.y0), [la1, lo1] = toLatLon(panel.x1, panel.y1);
  const toXY = (lat, lon) => [(lon - lon0) * rad * R * Math.cos(lat0 * rad), (lat - lat0) * rad * R];
  for (let x = Math.floor(tx(lo0)); x <= Math.floor(tx(lo1)) && x - Math.floor(tx(lo0)) < 16; x++) {
    for (let y = Math.floor(ty(la1)); y <= Math.floor(ty(la0)) && y - Math.floor(ty(la1)) < 16; y++) {
      const [ex0, ny0] = toXY(latOf(y), lonOf(x)), [ex1, ny1] = toXY(latOf(y + 1), lonOf(x + 1));
      const url = panel.scene.tiles.replace("{z}", z).replace("{x}", x).replace("{y}", y);
      el("image", { href: url, x: panel.sx(ex0), y: panel.sy(ny0), width: (ex1 - ex0) * panel.scale,
        height: (ny0 - ny1) * panel.scale, preserveAspectRatio: "none", opacity: 0.6 }, panel.tiles);
    }
  }
}

// ---------------------------------------------------------------- details of one drone
async function showDetails(panel, sysid) {
  const box = document.getElementById("details");
  box.hidden = false;
  box.replaceChildren();
  html("b", {}, box, `drone ${sysid} — ${panel.method}`);
  let row = null;
  if (gcs.mode === "live") {
    const r = await fetch(`/api/vehicle/${sysid}`);
    row = r.ok ? await r.json() : null;
  } else {
    const run = gcs.replay.runs[panel.method];
    row = Object.assign({}, (run.rows || []).find((v) => v.sysid === sysid) || {});
    row.flown_so_far_m = flownSoFar(run, run.sysid.indexOf(sysid), gcs.t);
  }
  gcs.details = row;
  const t = html("table", {}, box);
  const show = [["mission", "mission"], ["priority rank", "priority_rank"], ["real distance m", "real_distance_m"],
    ["travel distance m", "travel_distance_m"], ["flown so far m", "flown_so_far_m"], ["real time s", "real_time_s"],
    ["travel time s", "travel_time_s"], ["avoids (ticks)", "avoids"], ["arrived", "arrived"], ["state", "phase"]];
  for (const [label, key] of show) {
    if (!row || row[key] === undefined) continue;
    const tr = html("tr", {}, t);
    html("td", {}, tr, label);
    const v = row[key];
    html("td", { "data-key": key }, tr, v === null ? "-" : typeof v === "number" && !Number.isInteger(v) ? v.toFixed(3) : String(v));
  }
  if (!row) html("p", {}, box, "no data for this drone yet");
  const close = html("button", { type: "button" }, box, "close");
  close.addEventListener("click", () => { box.hidden = true; });
}

// ---------------------------------------------------------------- live
function decodeFrame(msg) {
  const c = (a) => a.map((x) => (x === null ? null : x / 100));
  return { t: msg.t, p: c(msg.p), v: c(msg.v), b: msg.b, lq: msg.lq, f: msg.f, o: msg.o,
    ph: msg.ph.map((k) => msg.phs[k]), mo: msg.mo.map((k) => msg.mos[k]), y: msg.y, sep: msg.sep, late: msg.late, m: msg.m };
}

function onScene(scene) {
  gcs.scene = scene;
  document.getElementById("title").textContent = `Swarm GCS — ${scene.name}`;
  const panels = document.getElementById("panels");
  for (const method of scene.methods) {
    if (!gcs.panels[method]) gcs.panels[method] = new Panel(scene, method, panels);
  }
  if (scene.control) setupControl();
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onopen = () => { gcs.connected = true; setStatus("live"); };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.k === "scene") { onScene(msg); return; }
    if (msg.k !== "f") return;
    const panel = gcs.panels[msg.m];
    if (!panel) return;
    gcs.frames++;
    gcs.t = msg.t;
    panel.render(decodeFrame(msg));
  };
  ws.onclose = () => {
    gcs.connected = false;
    setStatus("disconnected: the flight ended or the GCS stopped (the last positions stay shown)");
  };
}

// ---------------------------------------------------------------- control
function setupControl() {
  const bar = document.getElementById("control-bar");
  if (!bar.hidden) return;
  bar.hidden = false;
  const token = document.getElementById("token");
  const m = location.hash.match(/token=([^&]+)/);
  if (m) token.value = decodeURIComponent(m[1]);
  for (const b of bar.querySelectorAll("button[data-action]")) {
    b.addEventListener("click", () => command(b.dataset.action, token.value));
  }
}

async function command(action, token) {
  const msg = document.getElementById("control-msg");
  msg.textContent = `${action}…`;
  let status = 0, body = null;
  try {
    const r = await fetch(`/api/control/${action}`, { method: "POST", headers: { "X-GCS-Token": token } });
    status = r.status;
    body = await r.json();
  } catch (e) {
    body = { ok: false, error: String(e) };
  }
  gcs.lastControl = { action, status, body };
  msg.textContent = body && body.ok ? `${action}: accepted` : `${action}: refused (${status}) ${body ? body.error : ""}`;
}

// ---------------------------------------------------------------- replay
function fillForward(run) {
  // a vehicle not seen in a sample keeps its last known position (the tlog's gaps)
  const n = run.sysid.length;
  for (let k = 1; k < run.p.length; k++) {
    for (let c = 0; c < 3 * n; c++) if (run.p[k][c] === null) run.p[k][c] = run.p[k - 1][c];
  }
}

function frameIndex(run, t) {
  let lo = 0, hi = run.t.length - 1;
  if (t >= run.t[hi]) return hi;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (run.t[mid] <= t) lo = mid; else hi = mid - 1;
  }
  return lo;
}

function flownSoFar(run, i, t) {
  const K = frameIndex(run, t);
  let d = 0;
  for (let k = 1; k <= K; k++) {
    const a = run.p[k - 1], b = run.p[k];
    if (a[3 * i] === null || b[3 * i] === null) continue;
    d += Math.hypot(b[3 * i] - a[3 * i], b[3 * i + 1] - a[3 * i + 1], b[3 * i + 2] - a[3 * i + 2]) / 100;
  }
  return d;
}

function replayFrame(panel, run, t) {
  const k = frameIndex(run, t), kp = Math.max(0, k - 1);
  const n = run.sysid.length, p = run.p[k].map((x) => (x === null ? null : x / 100));
  const dt = run.t[k] - run.t[kp] || 1;
  const v = run.p[k].map((x, c) => (x === null || run.p[kp][c] === null ? null : (x - run.p[kp][c]) / 100 / dt));
  const o = rankPlaces(panel.scene);
  return { t: run.t[k], p, v, b: run.b[k], lq: new Array(n).fill(null), f: new Array(n).fill(0), o,
    ph: new Array(n).fill("replay"), mo: new Array(n).fill("-"), y: [], sep: run.sep[k] };
}

function seek(t) {
  gcs.t = Math.max(0, Math.min(gcs.tEnd, t));
  for (const [method, run] of Object.entries(gcs.replay.runs)) {
    const panel = gcs.panels[method];
    const k = frameIndex(run, gcs.t);
    // trails: the last TRAIL frames up to now
    panel.trails = panel.scene.vehicles.map(() => []);
    for (let j = Math.max(0, k - TRAIL); j < k; j++) {
      for (let i = 0; i < run.sysid.length; i++) {
        if (run.p[j][3 * i] !== null) panel.trails[i].push([panel.sx(run.p[j][3 * i] / 100), panel.sy(run.p[j][3 * i + 1] / 100)]);
      }
    }
    panel.render(replayFrame(panel, run, gcs.t));
  }
  document.getElementById("clock").textContent = `t = ${gcs.t.toFixed(1)} / ${gcs.tEnd.toFixed(1)} s`;
  document.getElementById("slider").value = gcs.tEnd > 0 ? Math.round((1000 * gcs.t) / gcs.tEnd) : 0;
}
gcs.seek = seek;

async function startReplay() {
  gcs.mode = "replay";
  const r = await fetch("/api/replay");
  const data = await r.json();
  gcs.replay = data;
  for (const run of Object.values(data.runs)) fillForward(run);
  gcs.tEnd = Math.max(...Object.values(data.runs).map((run) => run.t[run.t.length - 1] || 0));
  onScene(data.scene);
  document.getElementById("replay-bar").hidden = false;
  setStatus(`replay of ${Object.keys(data.runs).join(" and ")}`);
  const slider = document.getElementById("slider"), play = document.getElementById("play");
  let playing = false, wall = 0;
  slider.addEventListener("input", () => seek((slider.value / 1000) * gcs.tEnd));
  const step = (now) => {
    if (!playing) return;
    const speed = Number(document.getElementById("speed").value);
    seek(gcs.t + ((now - wall) / 1000) * speed);
    wall = now;
    if (gcs.t >= gcs.tEnd) { playing = false; play.textContent = "play"; return; }
    requestAnimationFrame(step);
  };
  play.addEventListener("click", () => {
    playing = !playing;
    play.textContent = playing ? "pause" : "play";
    if (playing) {
      if (gcs.t >= gcs.tEnd) gcs.t = 0;
      wall = performance.now();
      requestAnimationFrame(step);
    }
  });
  seek(0);
  gcs.ready = true;
}

async function start() {
  const r = await fetch("/api/scene");
  const scene = await r.json();
  if (scene.mode === "replay") { await startReplay(); return; }
  gcs.mode = "live";
  gcs.ready = true;
  connect();
}

start().catch((e) => setStatus(`error: ${e}`));
