// fm-sandbox viewer: replay run folders or watch a live run. No network but this page's own
// server; the plots are uPlot's (vendored in static/vendor/, MIT licence).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const EVENT_COLOURS = {
  attach: "#1565c0", detach: "#6a1b9a", penetrate: "#ef6c00", captured: "#2e7d32",
  extraction_complete: "#00838f", "safe stop": "#c62828", stop: "#c62828",
};
// each run its own colours (a comparison never shares one); within a run one per line
const RUN_COLOURS = [
  ["#1f4e9c", "#2e9d44", "#7b3fa0", "#00838f", "#c46a00", "#5d4037"],
  ["#d62728", "#ff7f0e", "#e377c2", "#8c8c00", "#17becf", "#9c27b0"],
];

const V = {
  mode: "replay", runs: [], cursor: 0, tmax: 1, follow: true, dirty: true,
  stats: { latencies: [], arrivals: [], frames: 0, received: 0, rows: 0, stopClickMs: null, ackMs: null, status: null },
};
window.viewer = V;
window.viewerStats = V.stats;
// the page's handler of the run's status messages, reachable for the browser tests (a
// sequence of snapshots the websocket may deliver, made deterministic)
V.applyStatus = (s) => status(s);

const $ = (id) => document.getElementById(id);

// ------------------------------------------------------------------ plots
function has(run, col) {
  const a = run.series[col];
  return a && a.some((v) => v !== null);
}
function marbles(run) {
  const n = run.summary.n_marbles || 0;
  return Array.from({ length: n }, (_, i) => i);
}
function posCol(run, i) {
  return has(run, `x${i}_true_m`) ? `x${i}_true_m` : `x${i}_meas_m`;
}
const PLOTS = [
  { id: "plot-position", title: "Position (dashed: desired)", y: "x (mm)", unit: "mm",
    empty: "no marble positions in this log", lines: (run) => [
    ...marbles(run).map((i) => ({ col: posCol(run, i), k: 1e3, label: `x${i}`, c: i })),
    ...run.summary.controlled.map((i) => ({ col: `xd${i}_m`, k: 1e3, label: `x_d${i}`, c: i, dot: true })),
  ] },
  { id: "plot-error", title: "Tracking error x − x_d", y: "error (mm)", unit: "mm",
    empty: "no controlled marble (no err*_m column)", lines: (run) =>
    run.summary.controlled.map((i) => ({ col: `err${i}_m`, k: 1e3, label: `err${i}`, c: i })) },
  { id: "plot-current", title: "Coil current (dashed: commanded)", y: "I (A)", unit: "A",
    empty: "no coil current in this log", lines: () => [
    { col: "act_coil_current_a", k: 1, label: "I", c: 4 },
    { col: "cmd_coil_current_a", k: 1, label: "I cmd", c: 4, dot: true },
  ] },
  { id: "plot-angles", title: "Magnet angles", y: "angle (deg)", unit: "deg",
    empty: "this run moves no magnet (no act_magnet*_angle_deg column)", lines: (run) =>
    Object.keys(run.series).filter((c) => /^act_magnet\d+_angle_deg$/.test(c))
      .map((c, j) => ({ col: c, k: 1, label: c.slice(4, 11), c: j + 1 })) },
  { id: "plot-forces", title: "Desired force", y: "F (µN)", unit: "µN",
    empty: "no desired force in this log (no fdes*_n column)", lines: (run) =>
    run.summary.controlled.map((i) => ({ col: `fdes${i}_n`, k: 1e6, label: `F_des${i}`, c: i })) },
];

// ------------------------------------------------------------------ plots (uPlot)
// One uPlot chart per panel, built from the panel's lines that have data. The charts share
// the time cursor (uPlot's cursor sync: hover values in every legend) and the time range:
// drag to zoom, the wheel to zoom about the pointer, shift + wheel to pan, double-click for
// the whole run; a click sets the time cursor. V.zoom is the shown range ([t0, t1] s), null:
// the whole run.
const SYNC = uPlot.sync("fm-view");
V.charts = {};
V.zoom = null;
V.exportCSV = (id) => exportCSV(id);
V.exportPNG = (id) => exportPNG(id);

// the lines of a panel that have data; "expected": those the run's facts promise before its
// first rows (a live page makes its charts then, not while the run goes)
function lineSets(p, expected) {
  const sets = [];
  V.runs.forEach((run, r) => {
    for (const ln of p.lines(run)) if (expected || has(run, ln.col)) sets.push({ ln, r, run });
  });
  return sets;
}
const signature = (sets) => sets.map(({ ln, r }) => `${r}:${ln.label}`).join();
// a line's values in the plot's unit, made once and then extended as rows come (live)
function scaled(run, ln) {
  const src = run.series[ln.col];
  if (!src) return [];  // a line expected before the first rows
  if (ln.k === 1) return src;
  run.scaled = run.scaled || {};
  let c = run.scaled[ln.col];
  if (!c || c.src !== src) c = run.scaled[ln.col] = { src, out: [] };
  for (let j = c.out.length; j < src.length; j++) c.out.push(src[j] === null ? null : src[j] * ln.k);
  return c.out;
}
// A live page draws at most LIVE_POINTS points per line (every k-th row, and the last): a
// run as fast as it goes has hundreds of thousands of rows, and the page shares the machine
// with the run. A replay draws every row.
const LIVE_POINTS = 20000;
function thin(cols) {
  const n = cols[0].length;
  if (V.mode !== "live" || n <= LIVE_POINTS) return cols;
  const k = Math.ceil(n / LIVE_POINTS);
  return cols.map((c) => {
    const out = [];
    for (let j = 0; j < n; j += k) out.push(c[j]);
    if ((n - 1) % k) out.push(c[n - 1]);
    return out;
  });
}
function plotData(sets) {
  const per = V.runs.map((run) => [run.series.t_s || []]);
  for (const { ln, r, run } of sets) per[r].push(scaled(run, ln));
  const used = per.filter((d) => d.length > 1).map(thin);
  if (used.length === 1) return used[0];
  return uPlot.join(used);  // runs on their own time bases: one table, nulls between
}
function fmtVal(v, unit) {
  if (v === null || v === undefined || !isFinite(v)) return "–";
  return `${Math.abs(v) >= 100 ? v.toFixed(1) : Math.abs(v) >= 1 ? v.toFixed(3) : v.toPrecision(3)} ${unit}`;
}
function xRange() {
  return V.zoom ? V.zoom : [0, Math.max(V.tmax, 1e-3)];
}
function chartWidth() {
  // a panel is the chart + 6 px (padding, border); two panels and the 8 px gap per row
  const w = $("plots").clientWidth;
  return w >= 900 ? Math.floor((w - 8) / 2) - 8 : Math.max(240, w - 8);
}

function buildPlots(expected) {
  for (const p of PLOTS) buildPlot(p, lineSets(p, expected));
}
// (re)make one panel's chart for these lines (none: the panel says why it is empty)
function buildPlot(p, sets) {
  {
    if (V.charts[p.id]) { V.charts[p.id]._gone = true; V.charts[p.id].destroy(); delete V.charts[p.id]; }
    const box = $(p.id);
    box.textContent = "";
    box.dataset.sig = signature(sets);
    const head = document.createElement("div");
    head.className = "plot-head";
    head.innerHTML = `<b>${esc(p.title)}</b>`;
    box.appendChild(head);
    if (!sets.length) {
      const e = document.createElement("p");
      e.className = "empty";
      e.textContent = V.mode === "live" && !V.runs[0].series.t_s ? "waiting for the first rows…" : p.empty;
      box.appendChild(e);
      box.dataset.empty = "1";
      return;
    }
    box.dataset.empty = "";
    for (const [what, fn] of [["CSV", () => download(`${p.id}.csv`, new Blob([exportCSV(p.id)], { type: "text/csv" }))],
      ["PNG", () => exportPNG(p.id).then((url) => downloadURL(`${p.id}.png`, url))]]) {
      const b = document.createElement("button");
      b.type = "button"; b.textContent = what; b.className = "export";
      b.title = `${what} of what this plot shows (the zoomed range, the lines shown)`;
      b.addEventListener("click", fn);
      head.appendChild(b);
    }
    const series = [{ label: "t", value: (u, v) => (v === null ? "–" : `${v.toFixed(3)} s`) }];
    for (const { ln, r } of sets) {
      const pal = RUN_COLOURS[r % RUN_COLOURS.length];
      series.push({
        label: V.runs.length > 1 ? `[${r + 1}] ${ln.label}` : ln.label,
        stroke: pal[ln.c % pal.length], width: ln.dot ? 1 : 1.5,
        dash: ln.dot ? [4, 4] : undefined, spanGaps: V.runs.length > 1, points: { show: false },
        value: (u, v) => fmtVal(v, p.unit),
      });
    }
    const host = document.createElement("div");
    box.appendChild(host);
    const u = new uPlot({
      width: chartWidth(), height: 210, series,
      scales: { x: { time: false, range: () => xRange() } },
      axes: [
        { label: "t (s)", labelSize: 18, size: 32 },
        { label: p.y, labelSize: 18, size: 58 },
      ],
      cursor: {
        sync: { key: SYNC.key, setSeries: false },
        drag: { x: true, y: false, dist: 4, setScale: false },
        bind: { dblclick: () => null },
      },
      legend: { live: true },
      hooks: {
        draw: [(uu) => drawOverlay(uu, p)],
        // the plotting area's place in the panel, once the chart is laid out (at its first
        // draw the axes are not yet placed)
        ready: [(uu) => requestAnimationFrame(() => measure(uu, box))],
        setSize: [(uu) => requestAnimationFrame(() => measure(uu, box))],
        setSelect: [(uu) => {
          if (uu.select.width > 3 && uu._dragged) {  // a drag (not a click on a redrawn chart)
            const a = uu.posToVal(uu.select.left, "x"), b = uu.posToVal(uu.select.left + uu.select.width, "x");
            setZoom([a, b]);
          }
          uu.setSelect({ left: 0, width: 0, top: 0, height: 0 }, false);
        }],
      },
    }, plotData(sets), host);
    u._sets = sets;
    V.charts[p.id] = u;
    const over = u.over;
    let downX = null;
    // the pointer's place from its client x and the plotting area's rectangle, not offsetX
    // (relative to whichever child of the area is under the pointer, e.g. the selection box)
    const posX = (e) => e.clientX - over.getBoundingClientRect().left;
    over.addEventListener("mousedown", (e) => { downX = e.clientX; u._dragged = false; });
    // wherever the button is released (a drag may end outside the chart), and before uPlot's
    // own handler (on the document too, but not capturing): a click seeks, a drag zooms
    const up = (e) => {
      if (u._gone) { document.removeEventListener("mouseup", up, true); return; } // remade
      if (downX === null) return;
      u._dragged = Math.abs(e.clientX - downX) >= 4;
      if (!u._dragged) setCursor(u.posToVal(posX(e), "x"));
      downX = null;
    };
    document.addEventListener("mouseup", up, true);
    over.addEventListener("dblclick", () => setZoom(null));
    over.addEventListener("wheel", (e) => {
      e.preventDefault();
      const [a, b] = xRange(), span = b - a;
      if (e.shiftKey) { const d = 0.1 * span * Math.sign(e.deltaY || e.deltaX); setZoom([a + d, b + d]); return; }
      const t = u.posToVal(posX(e), "x"), f = e.deltaY > 0 ? 1.25 : 0.8;
      setZoom([t - (t - a) * f, t + (b - t) * f]);
    }, { passive: false });
  }
}

// the shown time range of every plot; null: the whole run
function setZoom(z) {
  const T = Math.max(V.tmax, 1e-3);
  if (z) {
    let [a, b] = z;
    const span = Math.min(Math.max(b - a, 1e-3), T);
    if (a < 0) { a = 0; b = span; }
    if (b > T) { b = T; a = T - span; }
    z = span >= T - 1e-9 ? null : [a, b];
  }
  V.zoom = z;
  const [a, b] = xRange();
  for (const u of Object.values(V.charts)) u.setScale("x", { min: a, max: b });
  $("zoomreset").disabled = !V.zoom;
}

// event markers and the time cursor, over the lines
function drawOverlay(u, p) {
  const ctx = u.ctx, { top, height } = u.bbox;
  const marked = [];
  ctx.save();
  ctx.font = "11px sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "top";
  V.runs.forEach((run, r) => {
    // a protocol's step events first: the plant's (attach, detach, capture...) on a tick a
    // step also ends are drawn over them, in their own colours
    const step = (e) => e.kind.startsWith("step_");
    for (const e of [...run.events.filter(step), ...run.events.filter((e) => !step(e))]) {
      const col = EVENT_COLOURS[e.kind] || "#777";
      const x = Math.round(u.valToPos(e.t, "x", true)) + 0.5;
      marked.push(`${e.kind}@${e.t.toFixed(3)}`);
      if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) continue;
      ctx.strokeStyle = col; ctx.lineWidth = 1; ctx.setLineDash(r ? [2, 2] : [4, 3]);
      ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
      ctx.setLineDash([]); ctx.fillStyle = col;
      ctx.fillText(e.kind[0].toUpperCase(), x, top + 1);
    }
  });
  const cx = Math.round(u.valToPos(V.cursor, "x", true)) + 0.5;
  ctx.strokeStyle = "#e53935"; ctx.lineWidth = 1.5; ctx.setLineDash([]);
  ctx.beginPath(); ctx.moveTo(cx, top); ctx.lineTo(cx, top + height); ctx.stroke();
  ctx.restore();
  // for the tests and the readers of the page: where things are, CSS px in the panel (the
  // plotting area's place is measured when the chart is made or resized, not here: reading
  // it forces a layout, at every redraw)
  const box = $(p.id), g = u._geo || { left: 0 };
  box.dataset.events = marked.join(" ");
  box.dataset.tmin = String(u.scales.x.min);
  box.dataset.tmax = String(u.scales.x.max);
  box.dataset.cursorX = String(g.left + u.valToPos(V.cursor, "x"));
}
function measure(u, box) {
  const br = box.getBoundingClientRect(), or = u.over.getBoundingClientRect();
  u._geo = { left: or.left - br.left, right: or.right - br.left, top: or.top - br.top, bottom: or.bottom - br.top };
  box.dataset.left = String(u._geo.left);
  box.dataset.right = String(u._geo.right);
  box.dataset.top = String(u._geo.top);
  box.dataset.bottom = String(u._geo.bottom);
  box.dataset.cursorX = String(u._geo.left + u.valToPos(V.cursor, "x"));
  return u._geo;
}

// CSV of what the plot shows: the rows in the shown time range, the lines that are on
function exportCSV(id) {
  const u = V.charts[id];
  if (!u) return "";
  const p = PLOTS.find((q) => q.id === id);
  const on = u.series.map((s, i) => i).filter((i) => i === 0 || u.series[i].show);
  const unit = (i) => (i === 0 ? "s" : p.unit);
  const head = on.map((i) => `${i === 0 ? "t" : u.series[i].label} (${unit(i)})`);
  const [a, b] = [u.scales.x.min, u.scales.x.max];
  const lines = [head.map((h) => `"${h.replace(/"/g, '""')}"`).join(",")];
  const xs = u.data[0];
  for (let j = 0; j < xs.length; j++) {
    if (xs[j] < a - 1e-9 || xs[j] > b + 1e-9) continue;
    lines.push(on.map((i) => { const v = u.data[i][j]; return v === null || v === undefined ? "" : String(v); }).join(","));
  }
  return lines.join("\n") + "\n";
}
// PNG of the plot as shown: its title, the chart (axes, lines, markers, cursor), its legend
function exportPNG(id) {
  const u = V.charts[id];
  const p = PLOTS.find((q) => q.id === id);
  const src = u.ctx.canvas, dpr = src.width / u.width;
  const on = u.series.map((s, i) => i).filter((i) => i > 0 && u.series[i].show);
  const out = document.createElement("canvas");
  out.width = src.width; out.height = src.height + Math.round(44 * dpr);
  const c = out.getContext("2d");
  c.fillStyle = "#fff"; c.fillRect(0, 0, out.width, out.height);
  c.scale(dpr, dpr);
  c.fillStyle = "#222"; c.font = "bold 13px sans-serif"; c.textBaseline = "top";
  c.fillText(`${p.title} — ${V.runs.map((r) => r.summary.name).join(" vs ")}`, 6, 4);
  c.drawImage(src, 0, 22, u.width, u.height);
  let x = 6;
  c.font = "12px sans-serif";
  for (const i of on) {
    const s = u.series[i];
    c.fillStyle = s._stroke || s.stroke || "#222";
    c.fillRect(x, 26 + u.height, 14, 3);
    c.fillStyle = "#222";
    c.fillText(s.label, x + 18, 21 + u.height);
    x += 26 + c.measureText(s.label).width;
  }
  return Promise.resolve(out.toDataURL("image/png"));
}
function download(name, blob) { downloadURL(name, URL.createObjectURL(blob)); }
function downloadURL(name, url) {
  const a = document.createElement("a");
  a.href = url; a.download = name;
  document.body.appendChild(a); a.click(); a.remove();
}

function drawLegend() {
  const box = $("legend");
  box.textContent = "";
  V.runs.forEach((run, r) => {
    const s = document.createElement("span");
    const sw = document.createElement("i");
    sw.className = "swatch";
    sw.style.background = RUN_COLOURS[r % RUN_COLOURS.length][0];
    s.appendChild(sw);
    s.appendChild(document.createTextNode(`${V.runs.length > 1 ? `[${r + 1}] ` : ""}${run.summary.name} (${run.summary.scenario}${run.summary.rig ? ", rig" : ""})`));
    box.appendChild(s);
  });
  for (const k of Object.keys(EVENT_COLOURS)) {
    const s = document.createElement("span");
    s.dataset.colour = k; s.textContent = `| ${k}`;
    box.appendChild(s);
  }
  colourise(box);
}
// colours set from the script, not inline style attributes (the CSP allows no inline style)
function colourise(root) {
  for (const el of root.querySelectorAll("[data-colour]")) el.style.color = EVENT_COLOURS[el.dataset.colour] || "#444";
}

function redraw() {
  V.dirty = false;
  const t0 = performance.now();
  if (V.dataChanged) {  // new rows (live): the charts' data, the shown range kept if zoomed
    V.dataChanged = false;
    const [a, b] = xRange();
    for (const p of PLOTS) {
      const sets = lineSets(p), u = V.charts[p.id];
      if (signature(sets) !== $(p.id).dataset.sig) { buildPlot(p, sets); continue; } // new lines
      if (u) { u._sets = sets; u.setData(plotData(sets), false); u.setScale("x", { min: a, max: b }); }
    }
  } else for (const u of Object.values(V.charts)) u.redraw(false, false);
  $("tcur").textContent = `t = ${V.cursor.toFixed(2)} s`;
  const cur = $("cursor");
  cur.max = String(V.tmax);
  if (document.activeElement !== cur) cur.value = String(V.cursor);
  readout();
  drawPlan();
  // uPlot draws in a microtask queued meanwhile: measured after it
  queueMicrotask(() => { V.redrawMs = performance.now() - t0; });
}
function scheduleRedraw() {
  if (V.dirty) return;
  V.dirty = true;
  // plots at <= 5 Hz in a replay, 2 Hz while a run goes (whatever the row rate): a live page
  // may share the machine with the control loop, and its redraws are the page's CPU
  // and a live page's redraws take at most a tenth of its time: on a busy machine they come
  // less often rather than fall behind the frames
  setTimeout(redraw, V.mode === "live" ? Math.max(500, 10 * (V.redrawMs || 0)) : 200);
}

function readout() {
  const parts = [];
  V.runs.forEach((run, r) => {
    const ts = run.series.t_s;
    if (!ts || !ts.length) return;
    const k = indexAt(ts, V.cursor);
    const bits = marbles(run).map((i) => {
      const v = run.series[posCol(run, i)];
      return `x${i} ${v && v[k] !== null ? (v[k] * 1e3).toFixed(2) : "-"} mm`;
    });
    parts.push(`${V.runs.length > 1 ? `[${r + 1}] ` : ""}${bits.join(", ")}`);
  });
  $("readout").textContent = parts.join("   ");
}

function indexAt(ts, t) {
  let lo = 0, hi = ts.length - 1;
  if (hi < 0 || t < ts[0]) return 0;
  while (lo < hi) { const m = (lo + hi + 1) >> 1; if (ts[m] <= t + 1e-9) lo = m; else hi = m - 1; }
  return lo;
}

function esc(s) {
  return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
}

// ------------------------------------------------------------------ side panels
function drawEvents() {
  const items = [];
  V.runs.forEach((run, r) => run.events.forEach((e) => items.push({ ...e, r })));
  items.sort((a, b) => a.t - b.t);
  $("events").innerHTML = items.map((e) =>
    `<li data-kind="${esc(e.kind)}" data-t="${e.t}" data-run="${e.r}" data-colour="${esc(e.kind)}">` +
    `${e.t.toFixed(2)} s  ${esc(e.kind)}${e.detail ? ` (${esc(e.detail)})` : ""}${V.runs.length > 1 ? ` [${e.r + 1}]` : ""}</li>`).join("");
  colourise($("events"));
}

// ------------------------------------------------------------------ a protocol run's plan
// plan.json (docs/viewer.md): the steps, each with its planned start and end; the page marks
// the current step at the time cursor. A run that logged step events (step_started,
// step_done, step_failed) is shown by them: a step is running from its step_started, done or
// failed from its step_done/step_failed (the step's index from metrics.json, else the k-th
// step_started is the plan's k-th step in time order). A run without them is shown by the
// plan's times.
function stepProgress(run, t) {
  const steps = run.plan ? run.plan.steps : [];
  const st = steps.map(() => "");
  const pos = (idx) => steps.findIndex((s) => s.index === idx);
  let started = 0, last = -1, any = false;
  for (const e of [...run.events].sort((a, b) => a.t - b.t)) {
    if (!e.kind.startsWith("step_")) continue;
    any = true;
    if (e.t > t + 1e-9) continue;
    let j = typeof e.step === "number" ? pos(e.step) : -1;
    if (e.kind === "step_started") { if (j < 0) j = started; started += 1; last = j; }
    else if (j < 0) j = last;
    if (j < 0 || j >= steps.length) continue;
    st[j] = e.kind === "step_started" ? "running" : e.kind === "step_done" ? "done" : "failed";
  }
  if (!any) steps.forEach((s, j) => { st[j] = t < s.start_s - 1e-9 ? "" : t < s.end_s ? "running" : "past"; });
  return st;
}
function drawPlan() {
  const withPlan = V.runs.map((run, r) => ({ run, r })).filter(({ run }) => run.plan || run.planProblem);
  $("planbox").hidden = !withPlan.length;
  $("step").hidden = true;
  if (!withPlan.length) return;
  const two = V.runs.length > 1;
  $("plannote").textContent = withPlan.filter(({ run }) => run.planProblem)
    .map(({ run, r }) => `${two ? `[${r + 1}] ` : ""}plan not shown: ${run.planProblem}`).join("; ");
  const items = [];
  for (const { run, r } of withPlan) {
    if (!run.plan) continue;
    const st = stepProgress(run, V.cursor);
    run.plan.steps.forEach((s, j) => items.push(
      `<li data-run="${r}" data-index="${s.index}" data-t="${s.start_s}" data-state="${st[j]}"` +
      `${st[j] === "running" ? ' class="current"' : ""}>${two ? `[${r + 1}] ` : ""}` +
      `${s.index}. ${esc(s.kind)}${s.marbles.length ? ` (${s.marbles.map(esc).join(", ")})` : ""} ` +
      `${s.start_s.toFixed(2)}–${s.end_s.toFixed(2)} s${st[j] && st[j] !== "running" ? ` · ${st[j]}` : ""}</li>`));
    const cur = run.plan.steps.filter((_, j) => st[j] === "running");
    if (cur.length) {
      $("step").hidden = false;
      $("step").textContent = `${two ? `[${r + 1}] ` : ""}step ${cur.map((s) => `${s.index} ${s.kind}`).join(", ")} of ${run.plan.steps.length}`;
    }
  }
  V.stats.currentSteps = V.runs.map((run) => run.plan ? run.plan.steps.filter((_, j) => stepProgress(run, V.cursor)[j] === "running").map((s) => s.index) : []);
  const html = items.join("");
  if ($("plan").dataset.html !== html) { $("plan").innerHTML = html; $("plan").dataset.html = html; }
}

// every scalar of the metrics, nested ones as "marbles.0.mae_mm" (lists, e.g. events, are
// in the events panel)
function flat(obj, prefix, out) {
  for (const [k, v] of Object.entries(obj || {})) {
    if (v !== null && typeof v === "object" && !Array.isArray(v)) flat(v, `${prefix}${k}.`, out);
    else if (!Array.isArray(v)) out[prefix + k] = v;
  }
  return out;
}

// A live run's metrics come from the server (sandbox.control.metrics over the rows so far,
// the rules of metrics.json: "metrics" messages); when the run is over the table shows its
// metrics.json instead.
function liveMetrics(m) {
  if (V.final) return;
  V.runs[0].summary.metrics = m;
  V.stats.liveMetrics = m;
  drawMetrics();
}
function fmt(v) {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
  return v === null ? "-" : esc(v);
}
function drawMetrics() {
  const cols = V.runs.map((run) => flat(run.summary.metrics || {}, "", {}));
  const keys = [...new Set(cols.flatMap((c) => Object.keys(c)))];
  const head = `<tr><th>metric</th>${V.runs.map((r) => `<th>${esc(r.summary.name)}</th>`).join("")}</tr>`;
  $("metrics").innerHTML = head + keys.map((k) =>
    `<tr data-key="${esc(k)}"><td>${esc(k)}</td>${cols.map((c) => `<td>${k in c ? fmt(c[k]) : ""}</td>`).join("")}</tr>`).join("");
}

// ------------------------------------------------------------------ pool frames (replay)
// replay: the run's frame at the cursor; live, scrubbed back: the recorded camera frame (rig)
// or the pool re-rendered from the rows so far, until "live" is ticked again
function requestFrame(r) {
  const img = $(`pool${r}`);
  const run = V.runs[r];
  if (!img || !run || (V.mode === "live" && V.follow)) return;
  const t = Math.min(V.cursor, run.summary.t_end_s);
  if (img.dataset.loading === "1") { img.dataset.pending = String(t); return; }
  img.dataset.loading = "1";
  const url0 = V.mode === "live" ? `/api/live/frame?t=${t}` : `/api/run/${r}/frame?t=${t}`;
  fetch(url0).then((resp) => {
    if (!resp.ok) throw new Error(`frame: ${resp.status}`);
    const ft = resp.headers.get("X-Frame-T");
    const src = resp.headers.get("X-Frame-Source") || "";
    return resp.blob().then((b) => ({ b, ft, src }));
  }).then(({ b, ft, src }) => {
    const url = URL.createObjectURL(b);
    img.onload = () => {
      URL.revokeObjectURL(url);
      img.dataset.loading = "0";
      img.dataset.tries = "0";
      if (V.mode === "live" && V.follow) return; // back to live meanwhile: the newest wins
      img.dataset.t = ft; img.dataset.requested = String(t); img.dataset.source = src;
      img.dataset.k = "";
      const p = img.dataset.pending;
      if (p !== undefined && p !== "" && Number(p) !== t) { img.dataset.pending = ""; requestFrame(r); }
    };
    img.onerror = null;
    if (V.mode === "live") { V.decoding = false; V.nextFrame = null; } // a live frame's handler is gone
    img.src = url;
  }).catch(() => {
    // a frame that failed (the server busy, a worker's error): tried again, 5 times at most
    img.dataset.loading = "0";
    const tries = Number(img.dataset.tries || 0) + 1;
    img.dataset.tries = String(tries);
    V.stats.frameRetries = (V.stats.frameRetries || 0) + 1;
    if (tries <= 5) setTimeout(() => requestFrame(r), 200 * tries);
  });
}

function setCursor(t) {
  V.cursor = Math.max(0, Math.min(V.tmax, t));
  if (V.mode === "live") { V.follow = V.cursor >= V.tmax - 1e-6; $("follow").checked = V.follow; }
  V.runs.forEach((_, r) => requestFrame(r));
  redraw();
}

function poolCaption(run) {
  const s = run.summary;
  if (V.mode === "live") return s.rig ? " (the rig's camera, tracker overlay: circles, desired-x ticks)" : " (the simulated pool)";
  if (!s.rig) return " (re-rendered from the log)";
  return s.recorded_frames ? " (rig, camera frames)" : " (rig, re-rendered from the log)";
}
function makePools() {
  $("pools").innerHTML = V.runs.map((run, r) =>
    `<figure><figcaption>${esc(run.summary.name)} — ${esc(run.summary.scenario)}${poolCaption(run)}</figcaption>` +
    `<img class="pool" id="pool${r}" alt="pool of ${esc(run.summary.name)}"></figure>`).join("");
}

// ------------------------------------------------------------------ live
function liveRun(info) {
  const L = info.live;
  V.runs = [{ summary: { name: L.name, scenario: L.scenario, controlled: L.controlled, n_marbles: L.n_marbles, rig: L.rig, metrics: {}, t_end_s: 0 }, series: {}, events: [] }];
  V.columns = null;
  makePools();
  $("stop").hidden = false;
  $("statebox").hidden = false;
  $("followbox").hidden = false;
  $("play").hidden = true;
  connect();
  status(L.status);
}

// the websocket; a connection lost while the run may still go is made again every second (the
// server sends everything from the start again: "columns" resets the series)
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  V.ws = ws;
  ws.onopen = () => { V.saidReady = false; sayReady(); if (V.lost) { V.lost = false; timeline("connection back"); } };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") { onLive(JSON.parse(ev.data)); return; }
    const bytes = new Uint8Array(ev.data);   // JSON header, newline, then rows or a JPEG
    const nl = bytes.indexOf(10);
    const head = JSON.parse(new TextDecoder().decode(bytes.subarray(0, nl)));
    if (head.type === "rows") {             // float64, row-major, NaN where missing
      head.values = new Float64Array(ev.data.slice(nl + 1));
    } else {
      V.stats.arrivals.push(Date.now() - head.wall_ms); // tick -> message here (before decoding)
      head.jpeg = new Blob([bytes.subarray(nl + 1)], { type: "image/jpeg" });
    }
    onLive(head);
  };
  ws.onclose = () => {
    if (V.ws !== ws) return;
    const over = V.stats.status && OVER.includes(V.stats.status.state);
    if (over) { timeline("the server stopped serving this run"); $("conn").textContent = "server gone: the page shows what it had"; return; }
    if (!V.lost) timeline("connection lost: trying again");
    V.lost = true;
    $("conn").textContent = "connection lost: trying again every second (Stop still tries the server)";
    setTimeout(connect, 1000);
  };
}

function onLive(m) {
  const run = V.runs[0];
  if (m.type === "columns") {
    V.columns = m.columns;
    $("conn").textContent = "";
    run.series = {}; run.events = []; run.scaled = {};
    run.plan = m.plan || null; run.planProblem = m.plan_problem || "";
    // the run's facts as the runner set them (a page loaded during --live-wait had the defaults)
    for (const k of ["controlled", "n_marbles", "scenario"]) if (m[k] !== undefined) run.summary[k] = m[k];
    for (const c of m.columns) run.series[c] = [];
  } else if (m.type === "rows") {
    const cols = V.columns, nc = cols.length, vals = m.values;
    const series = cols.map((c) => run.series[c]);
    for (let i = 0; i < m.n; i++) {
      for (let j = 0; j < nc; j++) { const v = vals[i * nc + j]; series[j].push(v === v ? v : null); }
    }
    for (const [t, kinds] of m.events) {
      for (const kind of kinds.split(";")) {
        if (!kind) continue;
        run.events.push({ t, kind, detail: "" });
        if (kind === "captured") alarm("capture", `a marble was captured by a magnet at t = ${t.toFixed(2)} s`);
      }
    }
    if (m.events.length) drawEvents();
    V.stats.rows += m.n;
    V.dataChanged = true;
    const ts = run.series.t_s;
    if (ts.length) {
      V.tmax = Math.max(ts[ts.length - 1], 1e-3);
      run.summary.t_end_s = ts[ts.length - 1];
      if (V.follow) V.cursor = V.tmax;
    }
    scheduleRedraw();
  } else if (m.type === "frame") {
    V.stats.received += 1;
    if (!V.follow) return; // scrubbed back: the page shows the past until "live" again
    // one frame decoding at a time, the newest one waiting: a page that falls behind (a busy
    // machine) shows fewer frames, never none (a new src would abort the decoding one)
    if (V.decoding) { V.nextFrame = m; V.stats.skipped = (V.stats.skipped || 0) + 1; return; }
    showFrame(m);
  } else if (m.type === "metrics") {
    liveMetrics(m.metrics);
  } else if (m.type === "status") {
    status(m);
  }
}

// ------------------------------------------------------------------ the run's state
const OVER = ["finished", "stopped", "failed"];
const PHASE_TEXT = {
  starting: "waiting for the run to start", running: "running", stopping: "stopping",
  writing: "writing the outputs", finished: "finished", stopped: "stopped", failed: "FAILED",
};
function phaseOf(s) {
  if (!OVER.includes(s.state) && s.stop_reason) return "stopping";
  return s.state;
}
function canStop(s) {
  if (typeof s.stoppable === "boolean") return s.stoppable;
  return (s.state === "starting" || s.state === "running") && !s.stop_reason;
}
function clock() { return new Date().toTimeString().slice(0, 8); }
// every change of the run's state, as it happened, newest last
function timeline(text, cls) {
  V.timeline = V.timeline || [];
  V.timeline.push(text);
  const li = document.createElement("li");
  li.textContent = `${clock()}  ${text}`;
  if (cls) li.className = cls;
  $("timeline").appendChild(li);
}
function alarm(kind, text) {
  V.alarms = V.alarms || [];
  if (V.alarms.some((a) => a.kind === kind && a.text === text)) return;
  V.alarms.push({ kind, text });
  const li = document.createElement("li");
  li.dataset.kind = kind;
  li.textContent = `${kind.toUpperCase()}: ${text}`;
  $("alarms").appendChild(li);
  $("alarms").hidden = false;
  timeline(`alarm: ${kind}: ${text}`, "alarm");
}

function showFrame(m) {
  const img = $("pool0");
  const url = URL.createObjectURL(m.jpeg);
  V.decoding = true;
  const done = (ok) => {
    URL.revokeObjectURL(url);
    V.decoding = false;
    if (ok && V.follow) {
      V.stats.latencies.push(Date.now() - m.wall_ms);
      V.stats.frames += 1;
      img.dataset.k = String(m.k); img.dataset.t = String(m.t_s); img.dataset.source = "live";
    }
    const next = V.nextFrame;
    V.nextFrame = null;
    if (next && V.follow) showFrame(next);
  };
  img.onload = () => done(true);
  img.onerror = () => done(false);
  img.src = url;
}

function status(s) {
  if (!s) return;
  V.statusSeq = (V.statusSeq || 0) + 1;
  V.stats.status = s;
  const rig = V.runs[0] && V.runs[0].summary.rig;
  const phase = phaseOf(s);
  if (OVER.includes(phase) && s.stop_reason && V.phase !== "stopping" && V.phase !== phase) {
    // a fast stop: the server's snapshot of the stopping phase was overtaken by the run's end
    // (the status says a Stop was accepted, at stop_wall_ms): the phase happened, show it as
    // it was, Stop disabled
    V.phase = "stopping";
    timeline(`${PHASE_TEXT.stopping} (Stop from the viewer)`, "stopping");
    V.stats.stopButton = V.stats.stopButton || [];
    if (!V.stats.stopButton.some(([p]) => p === "stopping")) V.stats.stopButton.push(["stopping", false]);
  }
  if (phase !== V.phase) {
    V.phase = phase;
    let text = PHASE_TEXT[phase] || phase;
    if (phase === "stopping" && s.stop_reason) text += " (Stop from the viewer)";
    if (phase === "stopped" && s.stop_reason) text += " (from the viewer)";
    if (phase === "starting") text += " (Stop cancels it: nothing runs)";
    timeline(text, phase);
  }
  const el = $("status");
  el.textContent = `${PHASE_TEXT[phase] || phase} · ${s.ticks} ticks · ${s.viewers} page(s)`;
  el.className = `status ${phase}`;
  el.dataset.state = phase;
  $("stop").disabled = !canStop(s);
  V.stats.stopButton = V.stats.stopButton || [];
  if (!V.stats.stopButton.some(([p]) => p === phase)) V.stats.stopButton.push([phase, canStop(s)]);
  for (const a of s.alarms || []) alarm(a.kind, a.text);
  if (rig && s.zero_sent) {
    const i = typeof s.current_after_a === "number" ? s.current_after_a.toFixed(3) : "?";
    const msg = `rig acknowledged zeroing: coil current ${i} A (${s.safe_reason || ""})`;
    if (V.stats.ackMs === null) {
      V.stats.ackMs = Date.now();
      V.runs[0].events.push({ t: V.tmax, kind: "safe stop", detail: `coils zeroed: ${s.safe_reason || ""}` });
      drawEvents(); scheduleRedraw();
      timeline(msg, "ack");
    }
    $("ack").textContent = msg;
  } else if (rig && s.zero_attempted && OVER.includes(s.state)) {
    alarm("zeroing", "zeroing tried, NOT acknowledged by the rig: check the coil current");
    $("ack").textContent = "zeroing tried, not acknowledged by the rig";
  } else if (OVER.includes(s.state)) {
    const note = s.final && s.final.note ? `: ${s.final.note}` : "";
    $("ack").textContent = `${PHASE_TEXT[s.state]}${s.stop_reason ? " from the viewer" : ""}${note}`;
  }
  if (s.final) {
    V.final = true;
    V.runs[0].summary.metrics = s.final.metrics || s.final;
    drawMetrics();
    if (s.final.metrics && s.final.metrics.capture_expected && V.alarms && V.alarms.some((a) => a.kind === "capture")) {
      timeline("the capture was this task's aim (capture_expected)");
    }
  }
}

function stop() {
  if ($("stop").disabled || $("stop").hidden) return;
  V.stats.stopClickMs = Date.now();
  $("stop").disabled = true;
  timeline("Stop sent");
  const seq = V.statusSeq;
  const rig = V.runs[0] && V.runs[0].summary.rig;
  // the token in a header (not the URL: no log line, no referrer); the browser adds the
  // page's Origin, which the server checks as well
  fetch("/api/stop", { method: "POST", headers: { "X-Token": TOKEN } })
    .then((r) => r.json().then((j) => ({ code: r.status, j })))
    .then(({ code, j }) => {
      V.stats.stopCode = code;
      if (code === 200) {
        timeline("Stop accepted by the server");
        // not once the run is over: the websocket's "stopped" may have come before this reply
        const over = V.stats.status && OVER.includes(V.stats.status.state);
        if (V.stats.ackMs === null && !over) $("ack").textContent = rig ? "stop accepted: waiting for the rig to acknowledge the zeroing…" : "stop accepted: stopping…";
      } else {
        $("ack").textContent = `Stop refused (${code}): ${j.error || ""}`;
        timeline(`Stop refused (${code}): ${j.error || ""}`, "alarm");
      }
      // the answer's status, unless the websocket brought a newer one meanwhile (the run may
      // be over already: a stale "stopping" must not replace "stopped")
      if (j.status && V.statusSeq === seq) status(j.status);
      else if (!j.status) $("stop").disabled = false;
    })
    .catch((e) => {
      $("ack").textContent = `Stop could not be sent (${e}): press it again, or Ctrl-C in the terminal`;
      timeline("Stop could not be sent", "alarm");
      $("stop").disabled = false;
    });
}

// ------------------------------------------------------------------ start
async function init() {
  const info = await (await fetch("/api/info")).json();
  V.mode = info.mode;
  $("mode").textContent = info.mode === "live" ? "live" : "replay";
  if (info.mode === "live") {
    liveRun(info);
    $("title").textContent = `${info.live.scenario}${info.live.rig ? " on the rig" : ""}`;
  } else {
    for (let r = 0; r < info.runs.length; r++) {
      const d = await (await fetch(`/api/run/${r}/series`)).json();
      V.runs.push({ summary: info.runs[r], series: d.series, events: d.events, plan: d.plan || null, planProblem: d.plan_problem || "" });
    }
    V.tmax = Math.max(1e-3, ...V.runs.map((r) => r.summary.t_end_s));
    $("title").textContent = V.runs.map((r) => r.summary.name).join("  vs  ");
    $("status").textContent = `${V.runs.length} run(s)`;
    makePools();
    V.runs.forEach((_, r) => requestFrame(r));
  }
  $("cursor").step = String(1 / 30);
  drawLegend(); drawEvents(); drawMetrics();
  buildPlots(info.mode === "live"); redraw();
  V.ready = true;
  sayReady();
}

// a live page tells the server once it has drawn itself (--live-wait starts the run then)
function sayReady() {
  if (V.ready && !V.saidReady && V.ws && V.ws.readyState === WebSocket.OPEN) {
    V.saidReady = true;
    V.ws.send(JSON.stringify({ type: "ready" }));
  }
}

$("cursor").addEventListener("input", (e) => setCursor(Number(e.target.value)));
$("stop").addEventListener("click", stop);
$("follow").addEventListener("change", (e) => {
  if (e.target.checked) { setCursor(V.tmax); return; } // the newest frame again
  V.follow = false; requestFrame(0); redraw();         // hold here; the run goes on
});
$("events").addEventListener("click", (e) => { const li = e.target.closest("li"); if (li) setCursor(Number(li.dataset.t)); });
$("plan").addEventListener("click", (e) => { const li = e.target.closest("li"); if (li) setCursor(Number(li.dataset.t)); });
$("zoomreset").addEventListener("click", () => setZoom(null));
// the plots follow the page's width (two per row from 900 px)
new ResizeObserver(() => {
  const w = chartWidth();
  for (const [id, u] of Object.entries(V.charts)) {
    if (u.width !== w) u.setSize({ width: w, height: 210 });
  }
}).observe($("plots"));
let playing = null;
$("play").addEventListener("click", () => {
  if (playing) { clearInterval(playing); playing = null; $("play").textContent = "Play"; return; }
  $("play").textContent = "Pause";
  let last = performance.now();
  playing = setInterval(() => {
    const now = performance.now();
    setCursor(V.cursor + (now - last) / 1000);
    last = now;
    if (V.cursor >= V.tmax) $("play").click();
  }, 100);
});
document.addEventListener("keydown", (e) => {
  if (e.key === "Escape") { e.preventDefault(); stop(); return; } // Stop, wherever the focus is
  if (e.target.tagName === "INPUT" && e.target.type === "range") return;
  if (e.key === "ArrowRight") setCursor(V.cursor + 1 / 30);
  if (e.key === "ArrowLeft") setCursor(V.cursor - 1 / 30);
});
init();
