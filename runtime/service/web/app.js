// The live page of avis: one EventSource on /api/stream, uPlot charts, commands by POST.
"use strict";

const COLORS = ["#2563eb", "#ea580c", "#16a34a", "#dc2626"];
const state = {            // also read by the browser test (window.avisState)
  info: null, status: null, traceUpdates: 0, lastT: null, tfCurves: [], faultShownAt: null,
  events: new Map(), timing: [], model: null, tf: null, spectraUpdates: 0,
};
window.avisState = state;
const $ = (id) => document.getElementById(id);

function width(el) { return Math.max(300, el.parentElement.clientWidth - 24); }

function makePlot(id, series, opts) {
  const el = $(id);
  const o = Object.assign({
    width: width(el), height: 210, series: [{}].concat(series),
    legend: {show: true, live: false}, cursor: {drag: {x: true, y: false}},
    axes: [{stroke: "#4b5563", grid: {stroke: "#eef0f3"}}, {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, size: 58}],
  }, opts || {});
  const data = [[]].concat(series.map(() => []));
  const u = new uPlot(o, data, el);
  u._el = el;
  return u;
}

const chan = (name, unit) => [0, 1, 2, 3].map((i) => ({label: `${name}${i + 1}`, stroke: COLORS[i], width: 1.2,
  value: (u, v) => v == null ? "-" : v.toPrecision(3) + (unit ? " " + unit : "")}));
const logx = {x: {time: false, distr: 3, log: 10}};
// Log-axis labels: every decade, every other one when there are many (a force at rest spans 10+).
const decades = (u, v) => v.map((x) => (x == null ? "" : (v.length > 7 && Math.round(Math.log10(x)) % 2 ? "" :
  x.toExponential(0))));

const plots = {
  sy: makePlot("p-sy", chan("y"), {scales: Object.assign({y: {distr: 3, log: 10}}, logx), axes: [
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, label: "frequency [Hz]", labelSize: 18},
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, size: 62, values: decades}]}),
  su: makePlot("p-su", chan("u"), {scales: Object.assign({y: {distr: 3, log: 10}}, logx), axes: [
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, label: "frequency [Hz]", labelSize: 18},
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, size: 62, values: decades}]}),
  tf: makePlot("p-tf", [
    {label: "measured passive", stroke: "#475569", width: 2},
    {label: "measured active", stroke: "#ea580c", width: 2},
    {label: "passive, excited", stroke: "#94a3b8", width: 1, dash: [2, 3]},
    {label: "active, excited", stroke: "#fdba74", width: 1, dash: [2, 3]},
    {label: "model passive", stroke: "#475569", width: 1.2, dash: [6, 4]},
    {label: "model active", stroke: "#ea580c", width: 1.2, dash: [6, 4]},
  ], {scales: Object.assign({y: {range: [-60, 30]}}, logx), axes: [
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, label: "frequency [Hz]", labelSize: 18},
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, size: 50}]}),
  timing: makePlot("p-timing", [
    {label: "lateness p50", stroke: "#2563eb", width: 1.5},
    {label: "lateness p99", stroke: "#93c5fd", width: 1.5},
    {label: "exec p50", stroke: "#16a34a", width: 1.5},
    {label: "exec p99", stroke: "#86efac", width: 1.5},
  ], {scales: {x: {time: false}, y: {distr: 3, log: 10}}, axes: [
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, label: "seconds since the page's server started", labelSize: 18},
    {stroke: "#4b5563", grid: {stroke: "#eef0f3"}, size: 66}]}),
};

window.addEventListener("resize", () => { for (const p of Object.values(plots)) p.setSize({width: width(p._el), height: 210}); });

// ---------------------------------------------------------------------------------- status
function fmtT(s) { return s == null ? "-" : `${s.toFixed(3)} s`; }

function showStatus(msg) {
  const st = msg.status;
  state.status = st;
  const live = st && !msg.error && msg.age_s != null && msg.age_s < 2;
  $("conn-dot").className = "dot " + (live ? "live" : "dead");
  $("conn").textContent = live ? "live" : (msg.error || "no status");
  if (!st) return;
  const mode = $("mode");
  mode.textContent = st.mode;
  mode.className = "badge " + (st.mode === "passive" ? "passive" : "active");
  const pay = st.payload || {};
  $("payload").textContent = pay.payload || "-";
  $("payload").title = pay.config || "";
  $("rate").textContent = `${st.rate_hz} Hz`;
  $("looptime").textContent = `${st.loop_time_s.toFixed(1)} s (tick ${st.tick})`;
  $("driver").textContent = `${st.driver.name} (${st.driver.state})`;
  $("recording").textContent = st.recording ? `${st.recording.rows_written} rows` : "off";
  $("excitation").textContent = st.excitation ? `${st.excitation.kind} ${st.excitation.level_N} N` : "off";
  showFault(st);
  for (const e of st.events || []) state.events.set(e.n, e);
  showEvents();
  showModes(st);
  if (msg.timing) addTiming(msg.timing);
  const t = st.timing || {};
  $("timing-note").textContent = `overruns ${t.overruns} (skipped ${t.skipped_slots} slots), ` +
    `max lateness ${t.max_lateness_us == null ? "-" : t.max_lateness_us.toFixed(0)} µs`;
}

function showFault(st) {
  const f = st.fault, panel = $("fault-panel");
  const sup = st.supervisor || {};
  if (f) {
    panel.className = "panel fault latched";
    $("fault-text").textContent = `FAULT ${f.code}`;
    $("fault-detail").textContent = `${f.message}; at tick ${f.tick}, ${fmtT(f.t_s)} after start` +
      (f.channel ? `, sensor ${f.channel}` : "") + `; forces ramped to zero; send fault reset to leave`;
    if (state.faultShownAt == null) state.faultShownAt = performance.now();
  } else {
    panel.className = "panel fault ok";
    $("fault-text").textContent = "no fault latched";
    const recent = (sup.recent_faults || []).slice(-1)[0];
    $("fault-detail").textContent = `${sup.faults_total || 0} fault(s) since start` +
      (recent ? `; last: ${recent.code} at ${fmtT(recent.t_s)}` : "");
    state.faultShownAt = null;
  }
}

function showEvents() {
  const rows = [...state.events.values()].sort((a, b) => b.n - a.n).slice(0, 50);
  $("event-log").innerHTML = rows.map((e) =>
    `<tr class="${e.kind === "fault" ? "ev-fault" : ""}"><td class="t">${e.t_s.toFixed(2)} s</td>` +
    `<td class="k">${e.kind}</td><td>${escapeHtml(e.message)}</td></tr>`).join("") ||
    `<tr><td class="muted">no events yet</td></tr>`;
}

function escapeHtml(s) { return String(s).replace(/[&<>"]/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c])); }

function addTiming(p) {
  const last = state.timing[state.timing.length - 1];
  if (last && last.t === p.t) return;
  state.timing.push(p);
  if (state.timing.length > 240) state.timing.shift();
  const pos = (v) => (v == null || v <= 0 ? null : v);
  plots.timing.setData([state.timing.map((x) => x.t), state.timing.map((x) => pos(x.lateness_p50_us)),
    state.timing.map((x) => pos(x.lateness_p99_us)), state.timing.map((x) => pos(x.exec_p50_us)),
    state.timing.map((x) => pos(x.exec_p99_us))]);
}

// ---------------------------------------------------------------------------------- traces
function addTraces(m) {
  if (!m.t.length) return;
  if (!state.firstTraces) state.firstTraces = {ms: performance.now(), backlog: !!m.backlog, samples: m.t.length};
  state.traceUpdates++;
  state.lastT = m.t[m.t.length - 1];
  window.scopeAdd(m);
}

function showSpectra(m) {
  plots.sy.setData([m.f, ...m.y]);
  plots.su.setData([m.f, ...m.u]);
  state.spectraUpdates++;
  const st = state.status;
  const regime = st ? `${st.mode}, ${st.excitation ? `actuator excitation (${st.excitation.kind})` : "floor only"}` : "";
  $("spec-note").textContent = `${regime}; Welch over the last ${m.seconds.toFixed(1)} s, ${m.resolution_hz.toFixed(2)} Hz lines`;
}

// ------------------------------------------------------------------------ transmissibility
function interpLog(fx, fy, x) {  // fy(fx) at x, linear in log f; null outside
  const out = new Array(x.length).fill(null);
  if (!fx || !fx.length) return out;
  let j = 0;
  for (let i = 0; i < x.length; i++) {
    const xi = x[i];
    if (xi < fx[0] || xi > fx[fx.length - 1]) continue;
    while (j < fx.length - 2 && fx[j + 1] < xi) j++;
    const a = Math.log(fx[j]), b = Math.log(fx[j + 1]);
    const w = b > a ? (Math.log(xi) - a) / (b - a) : 0;
    out[i] = fy[j] + w * (fy[j + 1] - fy[j]);
  }
  return out;
}

const SIDES = ["passive", "active", "passive_excited", "active_excited"];

function drawTf() {
  const m = state.model && !state.model.error ? state.model : null;
  const tf = state.tf;
  const x = m ? m.f : (tf ? tf.f : []);
  if (!x.length) return;
  const measured = (side) => (tf && tf[side] ? interpLog(tf.f, tf[side].db, x) : x.map(() => null));
  const activeMode = tf && tf.active ? tf.active.label.split(" ")[0] : tf && tf.active_excited ? tf.active_excited.label.split(" ")[0] :
    (state.status && state.status.mode !== "passive" ? state.status.mode : "loop_shaping");
  const series = [x, measured("passive"), measured("active"), measured("passive_excited"),
    measured("active_excited"), m ? m.passive : x.map(() => null),
    m && m[activeMode] ? m[activeMode] : x.map(() => null)];
  plots.tf.setData(series);
  state.tfCurves = SIDES.filter((s) => tf && tf[s]);
  const parts = [];
  for (const s of SIDES) {
    if (tf && tf[s]) parts.push(`${tf[s].label}: ${tf[s].seconds.toFixed(0)} s, ${tf[s].segments} average${tf[s].segments === 1 ? "" : "s"}`);
  }
  if (tf && tf.has_base === false) parts.push("no floor sensors: cannot estimate");
  if (state.model && state.model.error) parts.push(state.model.error);
  else if (m) parts.push(`dashed: model (${m.payload}, ${activeMode})`);
  $("tf-note").textContent = parts.join("; ") || "waiting for data";
}

// -------------------------------------------------------------------------------- commands
async function command(req) {
  const out = $("cmd-reply");
  out.className = "muted reply";
  out.textContent = `${req.cmd} ...`;
  try {
    const r = await fetch("/api/command", {method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify(req)});
    const body = await r.json();
    out.className = "reply " + (body.ok ? "muted" : "err");
    out.textContent = body.ok ? `${req.cmd}: done` : `${req.cmd}: ${body.error}`;
  } catch (e) {
    out.className = "reply err";
    out.textContent = `${req.cmd}: ${e}`;
  }
}

function showModes(st) {
  const box = $("mode-buttons");
  const available = (st.payload && st.payload.modes) || [];
  if (!box.childElementCount && state.info) {
    for (const m of state.info.modes) {
      const b = document.createElement("button");
      b.textContent = m; b.dataset.mode = m;
      b.onclick = () => command({cmd: "mode", mode: m});
      box.appendChild(b);
    }
  }
  const control = state.info && state.info.control;
  for (const b of box.children) {
    b.classList.toggle("current", b.dataset.mode === st.mode);
    b.disabled = !control || !available.includes(b.dataset.mode) || !!st.fault;
  }
  for (const id of ["fault-reset", "ex-start", "ex-stop", "ex-kind", "ex-level", "ex-flo", "ex-fhi"]) $(id).disabled = !control;
  if (control) $("fault-reset").disabled = !st.fault;
}

$("fault-reset").onclick = () => command({cmd: "fault-reset"});
$("ex-stop").onclick = () => command({cmd: "excitation", action: "stop"});
$("ex-start").onclick = () => command({cmd: "excitation", action: "start", kind: $("ex-kind").value,
  channels: [1, 2, 3, 4], level_N: Number($("ex-level").value), f_lo_hz: Number($("ex-flo").value),
  f_hi_hz: Number($("ex-fhi").value)});

// ---------------------------------------------------------------------------------- stream
async function start() {
  state.info = await (await fetch("/api/info")).json();
  $("control-note").textContent = state.info.control ? "(enabled)" : "read-only: start the daemon with --web-control";
  if (state.info.model) state.model = state.info.model;
  for (const p of state.info.timing_history || []) addTiming(p);
  // The recent window first (the web process keeps it), so the first view shows data at once.
  const es = new EventSource(`/api/stream?backlog=${Math.max(30, window.avisScope.timebase)}`);
  const on = (name, fn) => es.addEventListener(name, (ev) => fn(JSON.parse(ev.data)));
  on("status", showStatus);
  on("traces", addTraces);
  on("spectra", showSpectra);
  on("transmissibility", (m) => { state.tf = m; drawTf(); });
  on("model", (m) => { state.model = m; drawTf(); });
  es.onerror = () => { $("conn-dot").className = "dot dead"; $("conn").textContent = "stream lost, retrying"; };
}
window.scopeInit();
start();
