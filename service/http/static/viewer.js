// mecaplan plan viewer: sends one POST /v1/plans and draws what the service answers.
// Every figure shown comes from the response; the page only arranges and formats it.
"use strict";

const $ = (id) => document.getElementById(id);
const SVG = "http://www.w3.org/2000/svg";
const WHEEL_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728"];
const DEFAULT_CLEARANCE = 0.25; // the API's default for `clearance` (API.md)
const KEY_STORE = "mecaplan.apiKey";
const RANDOM = "Random world";
const PASTED = "Pasted JSON";
const OUTLINE_INSTANTS = 5;

let presets = {};
let controllers = {}; // name -> {color, corners}: the service's registry (viewer/controllers.json)
let shown = null; // {request, plan} last drawn
let charts = [];
let animation = null;

const color = (name) => controllers[name]?.color || "#555";

function el(tag, attrs = {}, parent = null, ns = null) {
  const node = ns ? document.createElementNS(ns, tag) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "text") node.textContent = v;
    else node.setAttribute(k, v);
  }
  if (parent) parent.appendChild(node);
  return node;
}
const svg = (tag, attrs, parent) => el(tag, attrs, parent, SVG);
const pts = (rows) => rows.map((p) => `${p[0]},${p[1]}`).join(" ");

function fmt(v) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "boolean") return v ? "yes" : "no";
  if (typeof v === "number") {
    if (Number.isInteger(v)) return String(v);
    const a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(3);
    return String(Number(v.toPrecision(4)));
  }
  if (Array.isArray(v)) return v.map(fmt).join(", ");
  if (typeof v === "object") return Object.entries(v).map(([k, x]) => `${k} ${fmt(x)}`).join("; ");
  return String(v);
}

// ---------------------------------------------------------------- requests

function mulberry32(seed) {
  return () => {
    seed = (seed + 0x6d2b79f5) | 0;
    let t = Math.imul(seed ^ (seed >>> 15), 1 | seed);
    t = (t + Math.imul(t ^ (t >>> 7), 61 | t)) ^ t;
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
}

// A request with a few random boxes and discs between the origin and a random goal.
function randomWorld() {
  const seed = Math.floor(Math.random() * 1e6);
  const rnd = mulberry32(seed);
  const r2 = (x) => Math.round(x * 100) / 100;
  const goal = { x: r2(2.5 + rnd()), y: r2(-1.2 + 2.4 * rnd()) };
  const keepOff = [[0, 0], [goal.x, goal.y]];
  const obstacles = [];
  for (let tries = 0; tries < 60 && obstacles.length < 6; tries++) {
    const c = [r2(0.3 + (goal.x - 0.3) * rnd()), r2(-1.6 + 3.2 * rnd())];
    if (keepOff.some(([x, y]) => Math.hypot(c[0] - x, c[1] - y) < 1.0)) continue;
    if (rnd() < 0.5) {
      obstacles.push({ type: "circle", center: c, radius: r2(0.08 + 0.2 * rnd()) });
    } else {
      const w = 0.1 + 0.25 * rnd(), h = 0.1 + 0.25 * rnd();
      obstacles.push({ type: "rectangle", min: [r2(c[0] - w), r2(c[1] - h)], max: [r2(c[0] + w), r2(c[1] + h)] });
    }
  }
  return { start: { x: 0, y: 0, theta: 0 }, goal, obstacles, clearance: 0.15, planner: { seed } };
}

function pick() {
  const name = $("preset").value;
  if (name === RANDOM) $("request").value = JSON.stringify(randomWorld(), null, 2);
  else if (name === PASTED) { $("request").value = ""; $("request").focus(); }
  else $("request").value = JSON.stringify(presets[name], null, 2);
}

function headers() {
  const h = { "content-type": "application/json", accept: "application/json, application/problem+json" };
  const typed = $("api-key").value.trim();
  if (typed) sessionStorage.setItem(KEY_STORE, typed);
  const key = sessionStorage.getItem(KEY_STORE);
  if (key) { h.authorization = `Bearer ${key}`; h["x-api-key"] = key; }
  return h;
}

async function send() {
  hideError();
  let body;
  try {
    body = JSON.parse($("request").value);
  } catch (e) {
    return showError({ title: "The request is not valid JSON", errors: [{ field: "body", message: e.message }] });
  }
  $("send").disabled = true;
  document.body.dataset.state = "planning";
  setStatus("planning…");
  const began = performance.now();
  let response, text;
  try {
    response = await fetch("v1/plans", { method: "POST", headers: headers(), body: JSON.stringify(body) });
    text = await response.text();
  } catch (e) {
    return showError({ title: "The service could not be reached", detail: String(e) });
  } finally {
    $("send").disabled = false;
  }
  let data = null;
  try { data = JSON.parse(text); } catch { /* not JSON: shown as text below */ }
  if (response.status === 401 || response.status === 403) {
    $("auth").hidden = false;
    $("api-key").focus();
    return showError(Object.assign({ title: "This service requires an API key" }, data || {},
      { hint: "Enter the key in the API key field and press Plan again." }));
  }
  if (!response.ok || !data) {
    return showError(data || { title: `HTTP ${response.status}`, detail: text.slice(0, 400) });
  }
  try {
    render(body, data);
  } catch (e) {
    return showError({ title: "The answer could not be drawn", detail: String(e) });
  }
  setStatus(`answered in ${((performance.now() - began) / 1000).toFixed(1)} s`);
  document.body.dataset.state = "drawn";
}

function setStatus(text) { $("status").textContent = text; }

function hideError() { $("error").hidden = true; $("error").replaceChildren(); }

// A problem+json answer (code, detail, errors[].field/message) as a readable message.
function showError(problem) {
  const box = $("error");
  box.replaceChildren();
  const head = el("p", {}, box);
  el("strong", { text: problem.title || "Error" }, head);
  if (problem.code || problem.status) {
    head.append(` (${[problem.code, problem.status].filter(Boolean).join(", ")})`);
  }
  const errors = problem.errors || [];
  if (errors.length) {
    const list = el("ul", {}, box);
    for (const e of errors) {
      const item = el("li", {}, list);
      el("code", { class: "field", text: e.field || "body" }, item);
      item.append(`: ${e.message}`);
    }
  } else if (problem.detail) {
    el("p", { text: problem.detail }, box);
  }
  if (problem.hint) el("p", { text: problem.hint }, box);
  box.hidden = false;
  document.body.dataset.state = "error";
  setStatus("");
}

// ---------------------------------------------------------------- drawing

function render(request, plan) {
  stopAnimation();
  shown = { request, plan };
  const names = Object.keys(plan.controllers || {});
  const withTrajectory = names.filter((n) => plan.controllers[n].validation?.trajectory?.length);
  const select = $("outline-of");
  const keep = select.value;
  select.replaceChildren(...withTrajectory.map((n) => el("option", { value: n, text: n })));
  if (withTrajectory.includes(keep)) select.value = keep;
  $("animate").disabled = withTrajectory.length === 0;
  drawSummary(plan);
  drawWorld(request, plan);
  drawTable(plan);
  drawCharts(plan);
  drawLegs(plan);
}

function drawSummary(plan) {
  const p = plan.path, f = plan.footprint;
  const rows = [
    ["path length", `${fmt(p.length)} m`],
    ["vertices", fmt(p.vertex_count ?? p.waypoints.length)],
    ["min clearance", `${fmt(p.min_clearance)} m`],
    ["planner", `${p.planner} in ${fmt(p.planning_time_s)} s`],
    ["footprint", f ? `${f.type}${f.reach_m !== undefined ? `, reach ${fmt(f.reach_m)} m` : ""}` : "—"],
    ["plan id", plan.id],
  ];
  $("summary").replaceChildren(...rows.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: v })]));
}

function worldBox(request, plan) {
  const b = plan.path.bounds || request.bounds;
  if (b) return [b.min, b.max];
  const xs = plan.path.waypoints.map((p) => p[0]), ys = plan.path.waypoints.map((p) => p[1]);
  return [[Math.min(...xs) - 1, Math.min(...ys) - 1], [Math.max(...xs) + 1, Math.max(...ys) + 1]];
}

function drawWorld(request, plan) {
  const root = $("world");
  root.replaceChildren();
  const [lo, hi] = worldBox(request, plan);
  const w = hi[0] - lo[0], h = hi[1] - lo[1];
  const unit = Math.max(w, h) / 200; // a marker size, in metres
  const world = svg("g", { id: "content", transform: "scale(1,-1)" }, root); // y up, metres
  svg("rect", { id: "bounds", class: "bounds", x: lo[0], y: lo[1], width: w, height: h }, world);

  const clearance = request.clearance ?? DEFAULT_CLEARANCE;
  const bands = svg("g", { class: "bands", id: "bands" }, world);
  const obstacles = svg("g", { id: "obstacles" }, world);
  for (const o of request.obstacles || []) {
    let shape;
    if (o.type === "circle") {
      // The disc grown by C: exactly the band a stroke of width 2C draws around a circle.
      const r = o.radius ?? 0, [cx, cy] = o.center;
      svg("circle", { class: "band", cx, cy, r: r + clearance, "stroke-width": 0 }, bands);
      shape = svg("circle", { class: "obstacle", cx, cy, r: Math.max(r, unit) }, obstacles);
    } else {
      const corners = o.type === "rectangle"
        ? [o.min, [o.max[0], o.min[1]], o.max, [o.min[0], o.max[1]]] : o.points;
      svg("polygon", { class: "band", points: pts(corners), "stroke-width": 2 * clearance }, bands);
      shape = svg("polygon", { class: "obstacle", points: pts(corners) }, obstacles);
    }
    svg("title", {}, shape).textContent = JSON.stringify(o);
  }

  const names = Object.keys(plan.controllers || {});
  // A controller whose waypoints are its corners (the staircase) has them drawn, dashed.
  for (const [name, about] of Object.entries(controllers)) {
    const corners = about.corners && plan.controllers?.[name]?.waypoints;
    if (corners) svg("polyline", { id: about.corners, class: "corners", stroke: color(name),
      points: pts(corners) }, world);
  }
  svg("polyline", { id: "planned-path", class: "path", points: pts(plan.path.waypoints) }, world);
  const motions = svg("g", { id: "motions" }, world);
  for (const name of names) {
    const run = plan.controllers[name].validation?.trajectory;
    if (!run?.length) continue;
    const line = svg("polyline", { class: "trajectory", "data-controller": name, stroke: color(name),
      points: pts(run.map((r) => [r[1], r[2]])) }, motions);
    svg("title", {}, line).textContent = `${name} as driven in MuJoCo`;
  }
  svg("g", { id: "outlines" }, world);
  svg("g", { id: "robots" }, world);
  drawOutlines();

  fitView();
  drawLegend(plan, clearance, names);
}

// The view: the whole bounds, or the part where the plan is (still to scale, 1 m = 1 m).
function fitView() {
  const root = $("world");
  const content = root.querySelector("#content");
  if (!content) return;
  const bounds = root.querySelector("#bounds");
  bounds.style.display = "none";
  let box = content.getBBox(); // world coordinates, without the bounds and the band strokes
  bounds.style.display = "";
  let pad = 0.02 * Math.max(box.width, box.height) + (shown.request.clearance ?? DEFAULT_CLEARANCE);
  if ($("view").value === "bounds" || !box.width) {
    box = bounds.getBBox();
    pad = 0.02 * Math.max(box.width, box.height);
  }
  root.setAttribute("viewBox", `${box.x - pad} ${-(box.y + box.height) - pad} `
    + `${box.width + 2 * pad} ${box.height + 2 * pad}`);
  // Start and goal, sized to the view; labels outside the flipped group so they read upright.
  root.querySelector("#markers")?.remove();
  const size = Math.max(box.width, box.height) / 150;
  const markers = svg("g", { id: "markers" }, root);
  const path = shown.plan.path.waypoints;
  for (const [p, name] of [[path[0], "start"], [path[path.length - 1], "goal"]]) {
    svg("circle", { class: name, cx: p[0], cy: -p[1], r: 1.5 * size }, markers);
    const text = svg("text", { x: p[0] + 2 * size, y: -p[1] - 2 * size }, markers);
    text.textContent = name;
    text.style.fontSize = `${4 * size}px`;
  }
}

// The body outline (robot frame, as the response states it) turned by theta at a few instants.
function outline(parent, name, row, cls) {
  const shape = shown.plan.footprint?.outline;
  const deg = (row[3] * 180) / Math.PI;
  const attrs = { class: cls, stroke: color(name), fill: color(name), "data-controller": name,
    transform: `translate(${row[1]} ${row[2]}) rotate(${deg})` };
  if (shape?.length) return svg("polygon", { ...attrs, points: pts(shape) }, parent);
  return svg("circle", { ...attrs, r: 0.02 }, parent); // the point robot
}

function drawOutlines() {
  const group = document.querySelector("#world #outlines");
  if (!group || !shown) return;
  group.replaceChildren();
  const name = $("outline-of").value;
  const run = shown.plan.controllers[name]?.validation?.trajectory;
  if (!run?.length) return;
  for (let k = 0; k < OUTLINE_INSTANTS; k++) {
    const row = run[Math.round((k * (run.length - 1)) / (OUTLINE_INSTANTS - 1))];
    svg("title", {}, outline(group, name, row, "outline")).textContent = `${name} at t = ${fmt(row[0])} s`;
  }
}

function drawLegend(plan, clearance, names) {
  const items = [
    ["#1565c0", "planned path"],
    ...Object.entries(controllers).filter(([, about]) => about.corners)
      .map(([name, about]) => [color(name), `${name} ${about.corners} (dashed)`]),
    ["#ffcc80", `clearance band C = ${fmt(clearance)} m`],
    ["#37474f", "obstacles"],
  ];
  for (const n of names) {
    const v = plan.controllers[n].validation;
    const verdict = v ? (v.passed ? "passed" : "failed") : "not validated";
    items.push([color(n), `${n} in MuJoCo (${verdict})`]);
  }
  $("legend").replaceChildren(...items.map(([c, t]) => {
    const li = el("li", { text: t });
    li.prepend(el("i", { style: `background:${c}` }));
    return li;
  }));
}

// ---------------------------------------------------------------- animation

function stopAnimation() {
  if (animation) cancelAnimationFrame(animation.frame);
  animation = null;
  $("animate").textContent = "Animate";
  $("clock").textContent = "";
  document.querySelector("#world #robots")?.replaceChildren();
}

function toggleAnimation() {
  if (animation) return stopAnimation();
  if (!shown) return;
  const group = document.querySelector("#world #robots");
  const runs = Object.entries(shown.plan.controllers)
    .map(([name, c]) => ({ name, run: c.validation?.trajectory || [], at: 0 }))
    .filter((r) => r.run.length);
  for (const r of runs) r.shape = outline(group, r.name, r.run[0], "robot");
  const end = Math.max(...runs.map((r) => r.run[r.run.length - 1][0]));
  const began = performance.now();
  $("animate").textContent = "Stop";
  const step = () => {
    const t = (performance.now() - began) / 1000;
    for (const r of runs) {
      while (r.at + 1 < r.run.length && r.run[r.at + 1][0] <= t) r.at++;
      const row = r.run[r.at];
      r.shape.setAttribute("transform", `translate(${row[1]} ${row[2]}) rotate(${(row[3] * 180) / Math.PI})`);
    }
    $("clock").textContent = `t = ${Math.min(t, end).toFixed(1)} s of ${end.toFixed(1)} s`;
    if (t < end) animation.frame = requestAnimationFrame(step);
    else { animation = null; $("animate").textContent = "Animate"; }
  };
  animation = { frame: requestAnimationFrame(step) };
}

// ---------------------------------------------------------------- table, charts, legs

function failuresOf(validation) {
  return Array.isArray(validation?.failures) ? validation.failures : [];
}

function drawTable(plan) {
  const names = Object.keys(plan.controllers || {});
  const table = $("metrics");
  table.replaceChildren();
  const head = el("tr", {}, el("thead", {}, table));
  el("th", { text: "" }, head);
  for (const n of names) el("th", { text: n, style: `color:${color(n)}` }, head);
  const body = el("tbody", {}, table);
  const keysOf = (part) => {
    const keys = [];
    for (const n of names) {
      for (const k of Object.keys(plan.controllers[n][part] || {})) {
        if (!keys.includes(k) && k !== "trajectory" && k !== "failures") keys.push(k);
      }
    }
    return keys;
  };
  for (const part of ["metrics", "validation"]) {
    el("th", { colspan: names.length + 1, text: part }, el("tr", { class: "section" }, body));
    for (const key of keysOf(part)) {
      const tr = el("tr", { "data-key": `${part}.${key}` }, body);
      el("td", { text: key }, tr);
      for (const n of names) {
        const values = plan.controllers[n][part];
        const v = values ? values[key] : undefined;
        const failed = (v === false && (key === "passed" || key === "keeps_clearance"))
          || (key === "reason" && v)
          || (part === "validation" && failuresOf(values).some((f) => f.criterion === key));
        const td = el("td", { text: fmt(v) }, tr);
        if (failed) td.className = "fail";
        else if (v === true && key === "passed") td.className = "pass";
      }
    }
    if (part === "validation" && names.some((n) => failuresOf(plan.controllers[n].validation).length)) {
      const tr = el("tr", { "data-key": "validation.failures" }, body);
      el("td", { text: "failures" }, tr);
      for (const n of names) {
        const failures = failuresOf(plan.controllers[n].validation);
        const td = el("td", { text: failures.map((f) => `${f.criterion}: ${fmt(f.measured)} ${f.unit || ""} `
          + `(threshold ${fmt(f.threshold)} ${f.unit || ""})`).join("; ") || "—" }, tr);
        if (failures.length) td.className = "fail";
      }
    }
  }
}

function drawCharts(plan) {
  for (const c of charts) c.destroy();
  charts = [];
  const box = $("charts");
  box.replaceChildren();
  const names = Object.keys(plan.controllers || {});
  const ends = names.map((n) => plan.controllers[n].wheel_schedule.intervals.at(-1)?.t_end || 0);
  const tmax = Math.max(...ends, 1e-3); // one time axis for all, so durations compare
  for (const name of names) {
    const schedule = plan.controllers[name].wheel_schedule;
    const iv = schedule.intervals;
    const holder = el("div", { class: "chart", id: `chart-${name}`, "data-controller": name }, box);
    el("h3", { text: `${name}: ${iv.length} intervals`, style: `color:${color(name)}` }, holder);
    if (!iv.length) continue;
    // Piecewise-constant speeds: each interval's value from its t_start, held to its t_end.
    const data = [iv.map((i) => i.t_start).concat(iv.at(-1).t_end)];
    schedule.wheel_order.forEach((_, w) => data.push(iv.map((i) => i.wheel_speeds[w]).concat(iv.at(-1).wheel_speeds[w])));
    const series = [{ label: "t (s)" }].concat(schedule.wheel_order.map((wheel, w) => ({
      label: wheel, stroke: WHEEL_COLORS[w % WHEEL_COLORS.length], width: 1.5,
      paths: uPlot.paths.stepped({ align: 1 }), points: { show: false },
    })));
    const opts = {
      width: Math.max(holder.clientWidth, 300), height: 200, series,
      scales: { x: { time: false, range: [0, tmax] } },
      axes: [{ label: "t (s)" }, { label: "rad/s" }],
      legend: { live: false },
    };
    charts.push(new uPlot(opts, data, holder));
  }
}

function drawLegs(plan) {
  const legs = plan.legs || [];
  const table = $("legs");
  table.replaceChildren();
  if (!legs.length) return;
  const keys = [];
  for (const leg of legs) for (const k of Object.keys(leg)) if (!keys.includes(k)) keys.push(k);
  const head = el("tr", {}, el("thead", {}, table));
  for (const k of ["leg", ...keys]) el("th", { text: k }, head);
  const body = el("tbody", {}, table);
  legs.forEach((leg, i) => {
    const tr = el("tr", {}, body);
    el("td", { text: i + 1 }, tr);
    for (const k of keys) el("td", { text: fmt(leg[k]) }, tr);
  });
}

// ---------------------------------------------------------------- start

async function init() {
  $("send").addEventListener("click", send);
  $("preset").addEventListener("change", pick);
  $("outline-of").addEventListener("change", drawOutlines);
  $("animate").addEventListener("click", toggleAnimation);
  $("view").addEventListener("change", fitView);
  $("request").addEventListener("keydown", (e) => { if (e.key === "Enter" && (e.ctrlKey || e.metaKey)) send(); });
  $("api-key").addEventListener("change", () => {
    const key = $("api-key").value.trim();
    if (key) sessionStorage.setItem(KEY_STORE, key);
    else sessionStorage.removeItem(KEY_STORE);
  });
  $("api-key").addEventListener("keydown", (e) => { if (e.key === "Enter") send(); });
  if (sessionStorage.getItem(KEY_STORE)) {
    $("auth").hidden = false;
    $("api-key").value = sessionStorage.getItem(KEY_STORE);
  }
  window.addEventListener("resize", () => {
    for (const c of charts) c.setSize({ width: Math.max(c.root.parentNode.clientWidth, 300), height: 200 });
  });
  try {
    presets = await (await fetch("viewer/presets.json")).json();
    controllers = await (await fetch("viewer/controllers.json")).json();
  } catch (e) {
    return showError({ title: "The ready requests or the controllers could not be loaded",
      detail: String(e) });
  }
  const names = Object.keys(presets).concat(RANDOM, PASTED);
  $("preset").replaceChildren(...names.map((n) => el("option", { value: n, text: n })));
  pick();
  send();
}

init();
