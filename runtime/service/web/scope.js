// The scope of the live page: every recorded signal, a time base from 1 s to 5 min, pause,
// single-shot trigger on a level or a fault, zoom on both axes, cursors, the archive's history
// and export of what is shown. Fed by app.js (scopeAdd for each "traces" message).
"use strict";

// Channels: key, the message group and index, unit, lane (one plot per unit), colour, dash.
const PALETTE = {y: ["#2563eb", "#ea580c", "#16a34a", "#dc2626"], b: ["#334155", "#0d9488", "#a855f7", "#ca8a04"],
  u: ["#2563eb", "#ea580c", "#16a34a", "#dc2626"], e: ["#be185d", "#0369a1", "#4d7c0f", "#9a3412"]};
const GEN_NAMES = [["heave", "m/s²"], ["tilt_x", "rad/s²"], ["tilt_y", "rad/s²"], ["twist", "m/s²"]];
const CHANNELS = [];
for (const [g, title, unit, dash] of [["y", "plate", "m/s²", null], ["b", "floor", "m/s²", [5, 3]],
  ["u", "force", "N", null], ["e", "excitation", "N", [5, 3]]]) {
  for (let i = 0; i < 4; i++) CHANNELS.push({key: `${g}${i + 1}`, g, i, unit, group: title, color: PALETTE[g][i], dash});
}
GEN_NAMES.forEach(([name, unit], i) => CHANNELS.push({key: name, g: "g", i, unit, group: "rigid body",
  color: ["#7c3aed", "#0891b2", "#db2777", "#65a30d"][i], dash: null}));
CHANNELS.push({key: "fault", g: "fault", i: null, unit: "flag", group: "fault", color: "#b91c1c", dash: null});
const CH = Object.fromEntries(CHANNELS.map((c) => [c.key, c]));
const LANES = [["m/s²", "acceleration [m/s²]"], ["rad/s²", "angular acceleration [rad/s²]"], ["N", "force [N]"],
  ["flag", "fault latched"]];
// Smallest y span per unit: a signal at rest (forces in passive) shows as a flat line on a
// small axis around it, never uPlot's 0..100 default.
const MIN_SPAN = {"m/s²": 1e-4, "rad/s²": 1e-3, "N": 1e-2, "flag": 1};
const KEEP_S = 300;       // the longest time base; the web process keeps as much (RECENT_S)
const DRAW_POINTS = 6000;  // drawn samples per series at most (stride-thinned beyond)

const scope = {            // also read by the browser test (window.avisScope)
  picked: ["y1", "y2", "y3", "y4", "b1", "u1", "u2", "u3", "u4"],
  timebase: 10, paused: false, source: "live", yAuto: true, buf: emptyBuf(), history: null,
  trig: {armed: false, src: "fault", level: 0, edge: "rising", fired: null, waitUntil: null},
  shown: null, draws: 0, cursors: {a: null, b: null}, plots: [], zoomed: false,
};
window.avisScope = scope;

function emptyBuf() {
  const four = () => [[], [], [], []];
  return {t: [], y: four(), u: four(), b: four(), e: four(), g: four(), fault: []};
}

function chanData(src, key) {
  const c = CH[key];
  return c.g === "fault" ? src.fault : (src[c.g] ? src[c.g][c.i] : null);
}

// ------------------------------------------------------------------------------- buffer
function scopeAdd(m) {
  if (!m.t.length) return;
  const b = scope.buf;
  if (b.t.length && m.t[0] < b.t[b.t.length - 1] - 1e-9) {
    const last = b.t[b.t.length - 1];
    if (m.backlog && m.t[m.t.length - 1] >= last) {  // a reconnect's backlog: only what we lack
      const k = bisect(m.t, last + 1e-9);
      const cut = (x) => (x ? x.slice(k) : x), whole = m;
      m = {t: cut(whole.t), fault: cut(whole.fault)};
      for (const g of ["y", "u", "b", "e", "g"]) if (whole[g]) m[g] = whole[g].map(cut);
      if (!m.t.length) return;
    } else scope.buf = emptyBuf();  // loop time went back: a new daemon run
  }
  const buf = scope.buf;
  const prevLen = buf.t.length;
  buf.t.push(...m.t);
  for (const g of ["y", "u", "b", "e", "g"]) {
    for (let i = 0; i < 4; i++) {
      const src = m[g] ? m[g][i] : null;
      if (src) buf[g][i].push(...src); else for (let k = 0; k < m.t.length; k++) buf[g][i].push(null);
    }
  }
  buf.fault.push(...(m.fault || m.t.map(() => 0)));
  checkTrigger(prevLen);
  const tEnd = buf.t[buf.t.length - 1];
  let cut = 0;
  while (cut < buf.t.length && buf.t[cut] < tEnd - KEEP_S) cut++;
  if (cut > 2000 || (cut && buf.t.length > 80000)) {  // splice seldom: it copies every array
    buf.t.splice(0, cut); buf.fault.splice(0, cut);
    for (const g of ["y", "u", "b", "e", "g"]) for (let i = 0; i < 4; i++) buf[g][i].splice(0, cut);
  }
  if (!scope.paused && scope.source === "live") requestDraw();
}

// ------------------------------------------------------------------------------ trigger
function checkTrigger(from) {
  const tr = scope.trig, buf = scope.buf;
  if (tr.fired && tr.waitUntil != null && buf.t[buf.t.length - 1] >= tr.waitUntil) {
    tr.waitUntil = null;  // the post-trigger part is in: freeze the shot
    setPaused(true, "single shot");
    scope.shown = shotWindow();
    showTrig();
    drawNow();
    return;
  }
  if (!tr.armed) return;
  const x = chanData(buf, tr.src);
  if (!x) return;
  for (let k = Math.max(1, from); k < x.length; k++) {
    const a = x[k - 1], v = x[k];
    if (a == null || v == null) continue;
    const lvl = tr.src === "fault" ? 0.5 : tr.level;
    const hit = tr.edge === "falling" && tr.src !== "fault" ? (a > lvl && v <= lvl) : (a < lvl && v >= lvl);
    if (hit) {
      tr.armed = false;
      tr.fired = {t: buf.t[k], src: tr.src, level: lvl, edge: tr.src === "fault" ? "fault" : tr.edge};
      tr.waitUntil = buf.t[k] + 0.75 * scope.timebase;  // 25 % before the trigger, 75 % after
      showTrig();
      return;
    }
  }
}

function shotWindow() {
  const t0 = scope.trig.fired.t - 0.25 * scope.timebase;
  return [t0, t0 + scope.timebase];
}

function showTrig() {
  const tr = scope.trig, el = document.getElementById("sc-trig-state");
  if (tr.armed) { el.textContent = `armed: ${tr.src === "fault" ? "a fault" : `${tr.src} ${tr.edge} through ${tr.level}`}`; el.className = "armed"; }
  else if (tr.fired && tr.waitUntil != null) { el.textContent = `fired at ${tr.fired.t.toFixed(3)} s, capturing`; el.className = "armed"; }
  else if (tr.fired) { el.textContent = `single shot: ${tr.fired.edge === "fault" ? "fault" : tr.fired.src + " " + tr.fired.edge} at ${tr.fired.t.toFixed(3)} s`; el.className = "fired"; }
  else { el.textContent = "not armed"; el.className = "muted"; }
}

// -------------------------------------------------------------------------------- plots
function laneUnits() {
  return LANES.map(([u]) => u).filter((u) => scope.picked.some((k) => CH[k].unit === u));
}

function yRange(unit) {
  return (u, min, max) => {
    if (min == null || max == null) return [-MIN_SPAN[unit], MIN_SPAN[unit]];
    if (unit === "flag") return [-0.1, 1.1];
    let span = max - min;
    if (span < MIN_SPAN[unit]) { const c = (max + min) / 2; return [c - MIN_SPAN[unit] / 2, c + MIN_SPAN[unit] / 2]; }
    return [min - 0.06 * span, max + 0.06 * span];
  };
}

function cursorPlugin() {
  return {hooks: {
    draw: (u) => {
      const ctx = u.ctx;
      const mark = (t, color, label) => {
        if (t == null) return;
        const x = u.valToPos(t, "x", true);
        if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) return;
        ctx.save(); ctx.strokeStyle = color; ctx.lineWidth = 1.5 * devicePixelRatio; ctx.setLineDash([4, 3]);
        ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
        ctx.fillStyle = color; ctx.font = `${11 * devicePixelRatio}px sans-serif`;
        ctx.fillText(label, x + 3, u.bbox.top + 12 * devicePixelRatio); ctx.restore();
      };
      mark(scope.cursors.a, "#0f766e", "A");
      mark(scope.cursors.b, "#9333ea", "B");
      if (scope.trig.fired && scope.source === "live") mark(scope.trig.fired.t, "#b91c1c", "T");
    },
  }};
}

function buildPlots() {
  for (const p of scope.plots) p.destroy();
  scope.plots = [];
  const box = document.getElementById("scope-plots");
  box.innerHTML = "";
  const units = laneUnits();
  const w = Math.max(400, box.clientWidth - 8);
  for (const unit of units) {
    // Floor and excitation first: drawn underneath, the plate and the forces on top of them.
    const under = (k) => (CH[k].g === "b" || CH[k].g === "e" ? 0 : 1);
    const keys = scope.picked.filter((k) => CH[k].unit === unit).sort((a, b) => under(a) - under(b));
    const el = document.createElement("div");
    el.className = "lane";
    box.appendChild(el);
    const h = unit === "flag" ? 125 : Math.max(150, Math.min(230, 460 / units.length));
    const u = new uPlot({
      width: w, height: h, plugins: [cursorPlugin()],
      series: [{label: "t", value: (u, v) => v == null ? "-" : v.toFixed(3) + " s"}].concat(keys.map((k) => ({
        label: k, stroke: CH[k].color, width: 1.2, dash: CH[k].dash || undefined,
        value: (u, v) => fmtV(v)}))),
      scales: {x: {time: false}, y: {range: yRange(unit)}},
      legend: {show: true, live: true},
      cursor: {y: false, drag: {x: true, y: true, uni: 30}, sync: {key: "scope", setSeries: false}},
      axes: [{stroke: "#4b5563", grid: {stroke: "#eef0f3"}, label: units[units.length - 1] === unit ? "loop time [s]" : "",
              labelSize: units[units.length - 1] === unit ? 18 : 0},
             {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, size: 66, label: LANES.find((l) => l[0] === unit)[1],
              splits: unit === "flag" ? () => [0, 1] : undefined,
              labelSize: 18, labelFont: "12px sans-serif"}],
      hooks: {setSelect: [(u) => { if (u.select.width > 2) onZoom(u); }]},
    }, [[]].concat(keys.map(() => [])), el);
    u._keys = keys; u._unit = unit;
    u.over.addEventListener("click", (ev) => placeCursor(u, ev));
    u.over.addEventListener("dblclick", () => { scope.zoomed = false; drawNow(); });
    scope.plots.push(u);
  }
  drawNow();
}

function onZoom(u) {
  // The other lanes follow the time range of a drag in one (each keeps its own y).
  const min = u.posToVal(u.select.left, "x"), max = u.posToVal(u.select.left + u.select.width, "x");
  scope.zoomed = true;
  if (!scope.paused) setPaused(true, "zoom");
  for (const p of scope.plots) if (p !== u) p.setScale("x", {min, max});
}

function placeCursor(u, ev) {
  if (u.select.width > 2) return;  // the end of a drag, not a click
  const t = u.posToVal(u.cursor.left, "x");
  if (ev.shiftKey || (scope.cursors.a != null && scope.cursors.b == null)) scope.cursors.b = t;
  else { scope.cursors.a = t; scope.cursors.b = null; }
  for (const p of scope.plots) p.redraw(false);
  showReadout();
}

// Values for the readouts: 4 digits; a force ramped to zero (1e-33 N) reads 0.
function fmtV(v) { return v == null ? "-" : Math.abs(v) < 1e-15 ? "0" : v.toPrecision(4); }

function bisect(t, x) { let lo = 0, hi = t.length; while (lo < hi) { const m = (lo + hi) >> 1; if (t[m] < x) lo = m + 1; else hi = m; } return lo; }

function sourceData() { return scope.source === "history" && scope.history ? scope.history : scope.buf; }

function currentWindow() {
  const src = sourceData();
  if (scope.source === "history") return src.t.length ? [src.t[0], src.t[src.t.length - 1]] : [0, 1];
  if (scope.paused && scope.shown) return scope.shown;
  if (!src.t.length) return [0, scope.timebase];
  const end = src.t[src.t.length - 1];
  return [end - scope.timebase, end];
}

// The samples of the window [t0, t1], all picked channels: what is shown and what export writes.
function windowRows(win) {
  const src = sourceData();
  const i0 = bisect(src.t, win[0]), i1 = bisect(src.t, win[1] + 1e-9);
  return {src, i0, i1};
}

let drawQueued = false;
function requestDraw() {
  if (drawQueued) return;
  drawQueued = true;
  requestAnimationFrame(() => { drawQueued = false; drawNow(); });
}

function drawNow() {
  const win = currentWindow();
  const {src, i0, i1} = windowRows(win);
  const step = Math.max(1, Math.ceil((i1 - i0) / DRAW_POINTS));
  const idx = [];
  for (let k = i1 - 1; k >= i0; k -= step) idx.push(k);
  idx.reverse();
  const t = idx.map((k) => src.t[k]);
  for (const u of scope.plots) {
    const data = [t].concat(u._keys.map((key) => { const x = chanData(src, key); return x ? idx.map((k) => x[k]) : t.map(() => null); }));
    u.setData(data, !scope.zoomed);
    if (!scope.zoomed) u.setScale("x", {min: win[0], max: win[1]});
  }
  scope.shownWindow = win;
  scope.shownSamples = i1 - i0;
  scope.shownLast = i1 > i0 ? src.t[i1 - 1] : null;
  scope.draws++;
  document.getElementById("sc-info").textContent = (scope.source === "history" ?
    `archive: ${scope.history.seconds.toFixed(1)} s, ${scope.history.t.length} samples (every ${scope.history.step} rows of ${scope.history.rate_hz} Hz)${scope.history.cut ? ", older rows beyond the read limit" : ""}; ${scope.history.files.map((f) => f.split("/").pop()).join(", ")}` :
    `live, ${(i1 - i0)} samples of ${scope.buf.t.length} held`) + (scope.paused ? ` — ${scope.pauseReason === "single shot" ? "single shot" : "paused"}` : "");
  showReadout();
}

function valueAt(key, t) {
  const src = sourceData(), x = chanData(src, key);
  if (!x || !src.t.length) return null;
  const k = Math.min(src.t.length - 1, bisect(src.t, t));
  return x[k];
}

function showReadout() {
  const c = scope.cursors, el = document.getElementById("sc-readout");
  if (c.a == null) { el.textContent = "click a plot to place cursor A, then B (shift-click moves B); drag to zoom x and y, double-click to fit"; return; }
  const fmt = (t) => scope.picked.map((k) => `${k} ${fmtV(valueAt(k, t))}`).join("  ");
  let s = `A ${c.a.toFixed(4)} s: ${fmt(c.a)}`;
  if (c.b != null) {
    const dt = c.b - c.a;
    s += `\nB ${c.b.toFixed(4)} s: ${fmt(c.b)}\nB-A ${dt.toFixed(4)} s` + (dt ? ` (1/Δt ${(1 / Math.abs(dt)).toPrecision(4)} Hz)` : "");
  }
  el.textContent = s;
}

// ------------------------------------------------------------------------------ controls
function setPaused(p, why) {
  scope.paused = p;
  if (p && !scope.shown) scope.shown = currentWindowLive();
  if (!p) { scope.shown = null; scope.zoomed = false; }
  const b = document.getElementById("sc-run");
  b.textContent = p ? "Run" : "Pause";
  b.classList.toggle("current", p);
  scope.pauseReason = p ? why : null;
}

function currentWindowLive() {
  const t = scope.buf.t;
  if (!t.length) return [0, scope.timebase];
  return [t[t.length - 1] - scope.timebase, t[t.length - 1]];
}

// A wider time base than the page holds: the older part from the web process's recent window.
async function fillBack(seconds) {
  const b = scope.buf;
  if (!b.t.length || b.t[0] <= b.t[b.t.length - 1] - seconds + 1) return;
  try {
    const m = await (await fetch(`/api/recent?seconds=${seconds}`)).json();
    const k = bisect(m.t, scope.buf.t[0] - 1e-9);  // only what is older than what we hold
    if (!k || scope.buf !== b) return;
    b.t.unshift(...m.t.slice(0, k)); b.fault.unshift(...m.fault.slice(0, k));
    for (const g of ["y", "u", "b", "e", "g"]) for (let i = 0; i < 4; i++) b[g][i].unshift(...m[g][i].slice(0, k));
    scope.filledBack = k;
    if (!scope.paused) requestDraw();
  } catch (e) { /* the live data keep coming; the wider window fills as they do */ }
}

async function loadHistory() {
  const el = document.getElementById("sc-info");
  el.textContent = "reading the archive ...";
  try {
    const r = await fetch(`/api/history?seconds=${scope.timebase}&points=4000`);
    const body = await r.json();
    if (!body.ok) { el.textContent = body.error; scope.historyError = body.error; return; }
    scope.history = body;
    scope.source = "history";
    setPaused(true, "history");
    scope.zoomed = false;
    document.getElementById("sc-hist").classList.add("current");
    drawNow();
  } catch (e) { el.textContent = `history: ${e}`; }
}

function download(name, href) {
  const a = document.createElement("a");
  a.href = href; a.download = name;
  document.body.appendChild(a); a.click(); a.remove();
}

function stamp() { return new Date().toISOString().replace(/[:]/g, "").replace(/\..*/, ""); }

function exportCsv() {
  const win = scope.zoomed && scope.plots.length ? [scope.plots[0].scales.x.min, scope.plots[0].scales.x.max] : currentWindow();
  const {src, i0, i1} = windowRows(win);
  const cols = scope.picked.map((k) => chanData(src, k));
  const lines = ["t," + scope.picked.join(",")];
  for (let k = i0; k < i1; k++) lines.push([src.t[k].toFixed(5)].concat(cols.map((x) => (x && x[k] != null ? +x[k].toPrecision(7) : ""))).join(","));
  const url = URL.createObjectURL(new Blob([lines.join("\n") + "\n"], {type: "text/csv"}));
  download(`avis-scope-${stamp()}.csv`, url);
  setTimeout(() => URL.revokeObjectURL(url), 10000);
  scope.exported = {rows: i1 - i0, columns: ["t"].concat(scope.picked)};
}

function exportPng() {
  const canv = scope.plots.map((u) => u.ctx.canvas);
  if (!canv.length) return;
  const pad = 8, head = 24 * devicePixelRatio;
  const W = Math.max(...canv.map((c) => c.width));
  const H = canv.reduce((s, c) => s + c.height + pad, head);
  const out = document.createElement("canvas");
  out.width = W; out.height = H;
  const ctx = out.getContext("2d");
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, W, H);
  ctx.fillStyle = "#111827"; ctx.font = `${13 * devicePixelRatio}px sans-serif`;
  ctx.fillText(`avis scope: ${scope.picked.join(", ")}; ${document.getElementById("sc-info").textContent}`, 8, 16 * devicePixelRatio);
  let y = head;
  canv.forEach((c, i) => {
    ctx.drawImage(c, 0, y);
    // The legend is HTML: the series names and colours go into the picture beside the trace.
    let x = 70 * devicePixelRatio;
    for (const k of scope.plots[i]._keys) {
      ctx.fillStyle = CH[k].color; ctx.fillRect(x, y + 4, 14 * devicePixelRatio, 3 * devicePixelRatio);
      ctx.fillStyle = "#111827"; ctx.fillText(k, x + 18 * devicePixelRatio, y + 10 * devicePixelRatio);
      x += (26 + 8 * k.length) * devicePixelRatio;
    }
    y += c.height + pad;
  });
  download(`avis-scope-${stamp()}.png`, out.toDataURL("image/png"));
}

function buildPicker() {
  const box = document.getElementById("sc-channels");
  const groups = [...new Set(CHANNELS.map((c) => c.group))];
  box.innerHTML = groups.map((g) => `<span class="grp"><b>${g}</b>` + CHANNELS.filter((c) => c.group === g).map((c) =>
    `<label style="--c:${c.color}"><input type="checkbox" value="${c.key}" ${scope.picked.includes(c.key) ? "checked" : ""}>${c.key}</label>`).join("") + "</span>").join("");
  box.addEventListener("change", () => {
    scope.picked = [...box.querySelectorAll("input:checked")].map((i) => i.value);
    buildPlots();
  });
  const trigSrc = document.getElementById("sc-trig-src");
  trigSrc.innerHTML = `<option value="fault">fault</option>` + CHANNELS.filter((c) => c.g !== "fault").map((c) => `<option>${c.key}</option>`).join("");
}

function scopeInit() {
  buildPicker();
  const $s = (id) => document.getElementById(id);
  $s("sc-timebase").onchange = (ev) => {
    scope.timebase = Number(ev.target.value);
    fillBack(scope.timebase);
    if (scope.source === "live") { scope.shown = scope.paused ? currentWindowLive() : null; scope.zoomed = false; drawNow(); }
  };
  $s("sc-run").onclick = () => {
    if (scope.paused) {
      scope.source = "live"; scope.history = null; $s("sc-hist").classList.remove("current");
      if (!scope.trig.armed) { scope.trig.fired = null; showTrig(); }
      setPaused(false); drawNow();
    } else { setPaused(true, "button"); drawNow(); }
  };
  $s("sc-single").onclick = () => {
    const tr = scope.trig;
    tr.src = $s("sc-trig-src").value; tr.level = Number($s("sc-trig-level").value); tr.edge = $s("sc-trig-edge").value;
    tr.armed = true; tr.fired = null; tr.waitUntil = null;
    scope.source = "live"; scope.history = null; $s("sc-hist").classList.remove("current");
    if (scope.paused) setPaused(false);
    checkTrigger(scope.buf.t.length);  // only what arrives from now on
    showTrig();
  };
  $s("sc-auto").onclick = () => { scope.zoomed = false; drawNow(); };
  $s("sc-hist").onclick = loadHistory;
  $s("sc-csv").onclick = exportCsv;
  $s("sc-png").onclick = exportPng;
  window.addEventListener("resize", () => buildPlots());
  showTrig();
  buildPlots();
}

window.scopeAdd = scopeAdd;
window.scopeInit = scopeInit;
