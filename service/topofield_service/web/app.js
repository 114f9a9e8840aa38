// TopoField dashboard: plain JS module, no build step. Everything goes through the public /v1
// API of the service that served this page. World frame: metres, x east, y north; the SVG
// draws world (x, y) at (x, -y) so north is up.
import { installRooms } from "./rooms.js";

const SVG = "http://www.w3.org/2000/svg";
const PALETTE = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4",
  "#f032e6", "#9a6324", "#469990", "#808000", "#000075", "#bfef45"];
const $ = (sel) => document.querySelector(sel);

const state = {
  scene: null, map: null, occupancy: null, colors: {}, vertices: new Map(),
  view: null, home: null, start: null, events: null, robots: new Map(), mapTag: null,
  floors: null, floor: 0,
};

// --- the API ---------------------------------------------------------------------------------
function token() { return sessionStorage.getItem("topofield-token") || ""; }

async function api(method, path, body) {
  const headers = {};
  if (token()) headers.Authorization = `Bearer ${token()}`;
  const init = { method, headers };
  if (body !== undefined) { headers["Content-Type"] = "application/json"; init.body = JSON.stringify(body); }
  const r = await fetch(path, init);
  if (r.status === 204) return null;
  const isJson = (r.headers.get("content-type") || "").includes("json");
  const data = isJson ? await r.json() : await r.text();
  if (!r.ok) {
    const msg = (data && data.detail) || `${r.status} ${r.statusText}`;
    throw new Error(`${method} ${path}: ${typeof msg === "string" ? msg : JSON.stringify(msg)}`);
  }
  return data;
}

function say(text, error = false) {
  const s = $("#status");
  s.textContent = text;
  s.classList.toggle("error", error);
}

function el(name, attrs = {}, parent = null) {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function html(tag, text, parent) {
  const e = document.createElement(tag);
  if (text !== undefined) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function fmtBytes(n) {
  if (n == null) return "";
  const u = ["B", "kB", "MB", "GB"]; let i = 0;
  while (n >= 1000 && i < u.length - 1) { n /= 1000; i++; }
  return `${n.toFixed(i ? 1 : 0)} ${u[i]}`;
}

// --- scenes ----------------------------------------------------------------------------------
async function loadScenes() {
  const data = await api("GET", "/v1/scenes");
  const body = $("#scenes tbody");
  body.replaceChildren();
  for (const s of data.scenes) {
    const tr = html("tr", undefined, body);
    tr.dataset.sceneId = s.scene_id;
    if (s.scene_id === state.scene) tr.classList.add("current");
    const a = html("a", s.scene_id, html("td", undefined, tr));
    a.addEventListener("click", () => openScene(s.scene_id));
    html("td", String(s.revision), tr);
    html("td", fmtBytes(s.size_bytes), tr);
    html("td", s.active_job ? "busy" : (s.loaded ? "loaded" : "on disk"), tr);
    const del = html("button", "delete", html("td", undefined, tr));
    del.type = "button";
    del.addEventListener("click", () => deleteScene(s.scene_id));
  }
  return data.scenes;
}

async function deleteScene(id) {
  if (!confirm(`Delete scene ${id}?`)) return;
  try { await api("DELETE", `/v1/scenes/${id}`); say(`deleted ${id}`); }
  catch (e) { say(e.message, true); }
  if (id === state.scene) { state.scene = null; $("#map").replaceChildren(); }
  await loadScenes();
}

async function showSceneInfo(id) {
  const s = await api("GET", `/v1/scenes/${id}`);
  const box = $("#scene-info");
  box.replaceChildren();
  html("h2", `Scene ${s.scene_id}`, box);
  const t = html("table", undefined, box);
  const row = (k, v) => { const tr = html("tr", undefined, t); html("td", k, tr); html("td", v, tr); };
  row("mode / preset", `${s.mode} / ${s.preset}`);
  row("revision", String(s.revision));
  row("updated", s.updated || "");
  row("size", fmtBytes(s.size_bytes));
  const tm = (s.metrics || {}).topomap || {};
  for (const [k, v] of Object.entries(tm)) if (typeof v === "number") row(k, String(+v.toFixed(3)));
  const train = (s.metrics || {}).train || {};
  for (const k of ["steps", "seconds", "final_loss"]) if (typeof train[k] === "number") row(`train ${k}`, String(+train[k].toFixed(3)));
}

// --- build jobs ------------------------------------------------------------------------------
function jobLine(job) {
  let box = document.querySelector(`.job[data-job-id="${job.id}"]`);
  if (!box) {
    box = html("div", undefined, $("#jobs"));
    box.className = "job"; box.dataset.jobId = job.id;
    html("div", "", box);
    html("div", undefined, box).className = "bar";
    box.lastChild.appendChild(document.createElement("div"));
  }
  box.firstChild.textContent = `${job.kind} ${job.scene_id}: ${job.state}${job.stage ? ` (${job.stage})` : ""}${job.error ? ` — ${job.error}` : ""}`;
  box.lastChild.firstChild.style.width = `${Math.round(100 * (job.progress || 0))}%`;
  return box;
}

async function followJob(id) {
  for (;;) {
    const job = await api("GET", `/v1/jobs/${id}`);
    jobLine(job);
    if (!["queued", "running"].includes(job.state)) {
      await loadScenes();
      if (job.state === "succeeded") openScene(job.scene_id);
      return job;
    }
    await new Promise((ok) => setTimeout(ok, 500));
  }
}

async function submitBuild(ev) {
  ev.preventDefault();
  const f = new FormData(ev.target);
  const body = { scene_id: f.get("scene_id"), replace: f.get("replace") === "on",
    build: { max_seconds: Number(f.get("max_seconds")) || undefined, evaluate: false } };
  const src = f.get("source");
  if (src === "synthetic") {
    body.synthetic = { rooms: Number(f.get("rooms")), frames: Number(f.get("frames")),
      seed: Number(f.get("seed")), width: 128, height: 96 };
  } else {
    body[src] = f.get("path");
  }
  try { const job = await api("POST", "/v1/scenes", body); say(`build job ${job.id} queued`); followJob(job.id); }
  catch (e) { say(e.message, true); }
}

// --- the map ---------------------------------------------------------------------------------
function setView(v) {
  state.view = v;
  $("#map").setAttribute("viewBox", `${v.x} ${v.y} ${v.w} ${v.h}`);
}

function toWorld(evt) {
  const svg = $("#map");
  const p = new DOMPoint(evt.clientX, evt.clientY).matrixTransform(svg.getScreenCTM().inverse());
  return [p.x, -p.y];
}

function regionColor(cls) {
  if (!(cls in state.colors)) state.colors[cls] = PALETTE[Object.keys(state.colors).length % PALETTE.length];
  return state.colors[cls];
}

function center(v) { return [v.bbox_center[0], v.bbox_center[1]]; }

// --- floors: a building's storeys, one at a time (its grid, its vertices, the stairs to it) ----
function floorQuery() { return state.floors && state.floors.length > 1 ? `?floor=${state.floor}` : ""; }

function onFloor(v) {
  if (!state.floors || state.floors.length < 2 || v.floor === null || v.floor === undefined) return true;
  if (v.node_type === "stairs") return (v.floors || [v.floor]).includes(state.floor);
  return v.floor === state.floor;
}

function floorSwitch() {
  const sel = $("#floor-switch");
  const floors = state.floors || [];
  sel.hidden = floors.length < 2;
  sel.replaceChildren();
  for (const f of floors) {
    const o = html("option", `${f.name} (${f.regions.length} rooms)`, sel);
    o.value = String(f.index);
  }
  sel.value = String(state.floor);
}

async function switchFloor(k) {
  state.floor = k;
  const url = new URL(location.href); url.searchParams.set("floor", String(k)); history.replaceState(null, "", url);
  state.occupancy = await api("GET", `/v1/scenes/${state.scene}/occupancy${floorQuery()}`).catch(() => null);
  $("#floor-switch").value = String(k);
  drawMap();
  say(`${state.scene}: ${state.floors[k].name}`);
}

async function loadMap(id) {
  const [map, floors] = await Promise.all([
    api("GET", `/v1/scenes/${id}/topomap`),
    api("GET", `/v1/scenes/${id}/floors`).catch(() => null),
  ]);
  state.floors = floors ? floors.floors : null;
  const wanted = Number(new URL(location.href).searchParams.get("floor"));
  if (!state.floors || !(state.floor < state.floors.length)) state.floor = 0;
  if (state.floors && Number.isInteger(wanted) && wanted >= 0 && wanted < state.floors.length) state.floor = wanted;
  const occ = await api("GET", `/v1/scenes/${id}/occupancy${floorQuery()}`).catch(() => null);
  state.map = map; state.occupancy = occ; state.vertices = new Map();
  state.colors = {};
  for (const lab of map.meta.region_labels || []) regionColor(lab);
  floorSwitch();
  drawMap();
}

function drawMap() {
  const svg = $("#map");
  const map = state.map;
  svg.replaceChildren();
  const layers = {};
  for (const name of ["occupancy", "heat", "edges", "regions", "rooms", "objects", "entrances", "overlay", "robots"]) {
    layers[name] = el("g", { id: `layer-${name}` }, svg);
  }
  state.layers = layers;
  let xmin = Infinity, ymin = Infinity, xmax = -Infinity, ymax = -Infinity;
  const grow = (x, y) => { xmin = Math.min(xmin, x); xmax = Math.max(xmax, x); ymin = Math.min(ymin, y); ymax = Math.max(ymax, y); };
  const occ = state.occupancy;
  if (occ) {
    const g = el("g", { transform: "scale(1,-1)" }, layers.occupancy);
    const w = occ.width * occ.resolution, h = occ.height * occ.resolution;
    el("image", { href: `/v1/scenes/${state.scene}/occupancy.png${floorQuery()}`, x: occ.origin[0], y: occ.origin[1],
      width: w, height: h, preserveAspectRatio: "none", class: "occupancy" }, g);
    grow(occ.origin[0], occ.origin[1]); grow(occ.origin[0] + w, occ.origin[1] + h);
  }
  const objectLabels = [];
  for (const v of map.vertices) {
    if (v.node_type === "floor" || !onFloor(v)) continue;  // the storey is the whole picture
    state.vertices.set(v.id, v);
    const [cx, cy] = center(v);
    const [ex, ey] = v.bbox_extent;
    grow(cx - ex / 2, cy - ey / 2); grow(cx + ex / 2, cy + ey / 2);
    let shape;
    if (v.node_type === "region") {
      const color = regionColor(v.class);
      shape = el("rect", { x: cx - ex / 2, y: -cy - ey / 2, width: ex, height: ey, fill: color, stroke: color }, layers.regions);
      const t = el("text", { x: cx - ex / 2 + 0.08, y: -cy - ey / 2 + 0.32 }, layers.overlay);
      t.textContent = `${v.name || v.class} (${v.id})`;
    } else if (v.node_type === "object") {
      const w = Math.max(ex, 0.12), h = Math.max(ey, 0.12);
      shape = el("rect", { x: cx - w / 2, y: -cy - h / 2, width: w, height: h, fill: "#888" }, layers.objects);
      const t = el("text", { class: "object-label" }, layers.overlay);
      t.textContent = v.class;
      objectLabels.push({ t, box: { x: cx - w / 2, y: -cy - h / 2, w, h } });
    } else if (v.node_type === "stairs") {
      shape = el("rect", { x: cx - ex / 2, y: -cy - ey / 2, width: ex, height: ey }, layers.entrances);
      const t = el("text", { x: cx - ex / 2 + 0.08, y: -cy + ey / 2 - 0.1 }, layers.overlay);
      t.textContent = `${v.name || "stairs"}: floors ${(v.floors || []).map((f) => f + 1).join("–")}`;
    } else {
      const r = 0.14;
      shape = el("polygon", { points: `${cx},${-cy - r} ${cx + r},${-cy} ${cx},${-cy + r} ${cx - r},${-cy}` }, layers.entrances);
    }
    shape.classList.add("vertex", v.node_type);
    shape.dataset.vertexId = String(v.id);
    shape.addEventListener("mouseenter", () => showCaption(v));
    shape.addEventListener("mouseleave", () => { $("#caption").hidden = true; });
  }
  placeLabels(objectLabels, [...layers.overlay.querySelectorAll("text:not(.object-label)")]);
  const kinds = new Set();
  for (const e of map.edges) {
    const a = state.vertices.get(e.start_node), b = state.vertices.get(e.end_node);
    if (!a || !b) continue;
    kinds.add(e.edge_type);
    el("line", { x1: a.bbox_center[0], y1: -a.bbox_center[1], x2: b.bbox_center[0], y2: -b.bbox_center[1],
      class: `edge ${e.edge_type}`, "data-edge-id": e.id }, layers.edges);
  }
  edgeToggles([...kinds].sort());
  const pad = 0.5;
  state.home = { x: xmin - pad, y: -ymax - pad, w: xmax - xmin + 2 * pad, h: ymax - ymin + 2 * pad };
  if (!state.view || state.view.scene !== state.scene) setView({ ...state.home, scene: state.scene });
  else setView(state.view);
  drawRobots();
  if (state.roomsUi) state.roomsUi.draw();
}

function edgeToggles(kinds) {
  const box = $("#edge-toggles");
  const off = new Set([...box.querySelectorAll("input")].filter((i) => !i.checked).map((i) => i.value));
  box.replaceChildren();
  for (const k of kinds) {
    const label = html("label", undefined, box);
    const cb = html("input", undefined, label);
    cb.type = "checkbox"; cb.value = k; cb.checked = !off.has(k);
    label.append(` ${k.replace("_", "–")}`);
    const apply = () => document.querySelectorAll(`#map .edge.${k}`).forEach((l) => l.classList.toggle("hidden", !cb.checked));
    cb.addEventListener("change", apply);
    apply();
  }
}

const overlaps = (a, b) => a.x < b.x + b.w && b.x < a.x + a.w && a.y < b.y + b.h && b.y < a.y + a.h;

// Object labels that do not collide: each label tries below, above, right of and left of its
// object (greedy, in order of the vertices) and takes the first place that overlaps no label
// placed before it, nor a region label; a label with no free place is hidden and its object's
// name shows on hover (the caption), so labels never run into each other ("chair" + "table").
function placeLabels(labels, fixed) {
  const taken = fixed.map((t) => { const b = t.getBBox(); return { x: b.x, y: b.y, w: b.width, h: b.height }; });
  const gap = 0.04;
  for (const { t, box } of labels) {
    t.setAttribute("x", 0); t.setAttribute("y", 0);
    const b = t.getBBox();
    const w = b.width, h = b.height, base = -b.y;  // base: from the box's top to the baseline
    const spots = [
      [box.x + box.w / 2 - w / 2, box.y + box.h + gap],
      [box.x + box.w / 2 - w / 2, box.y - gap - h],
      [box.x + box.w + gap, box.y + box.h / 2 - h / 2],
      [box.x - gap - w, box.y + box.h / 2 - h / 2],
    ];
    const spot = spots.find(([x, y]) => !taken.some((o) => overlaps({ x, y, w, h }, o)));
    if (!spot) { t.classList.add("label-hidden"); continue; }
    t.setAttribute("x", spot[0]); t.setAttribute("y", spot[1] + base);
    taken.push({ x: spot[0], y: spot[1], w, h });
  }
}

function showCaption(v) {
  const c = $("#caption");
  const edges = state.map.edges.filter((e) => e.start_node === v.id || e.end_node === v.id);
  c.replaceChildren();
  html("b", `${v.node_type} ${v.id}: ${v.name || v.class}`, c);
  if (v.caption) html("div", v.caption, c);
  for (const e of edges.slice(0, 8)) {
    const other = state.vertices.get(e.start_node === v.id ? e.end_node : e.start_node);
    html("div", `— ${e.edge_type} ${e.relationship || ""} ${other ? `${other.class} (${other.id})` : ""}`, c);
  }
  c.hidden = false;
}

// zoom (wheel) and pan (drag); a click without a drag is a query
function installPanZoom() {
  const svg = $("#map");
  let drag = null;
  svg.addEventListener("wheel", (evt) => {
    evt.preventDefault();
    if (!state.view) return;
    const [wx, wy] = toWorld(evt);
    const k = evt.deltaY > 0 ? 1.15 : 1 / 1.15;
    const v = state.view;
    setView({ ...v, x: wx - (wx - v.x) * k, y: -wy - (-wy - v.y) * k, w: v.w * k, h: v.h * k });
  }, { passive: false });
  svg.addEventListener("pointerdown", (evt) => { drag = { x: evt.clientX, y: evt.clientY, v: state.view, moved: false }; });
  svg.addEventListener("pointermove", (evt) => {
    if (!drag || !drag.v) return;
    const dx = evt.clientX - drag.x, dy = evt.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 4) drag.moved = true;
    if (!drag.moved) return;
    const scale = drag.v.w / svg.clientWidth;
    setView({ ...drag.v, x: drag.v.x - dx * scale, y: drag.v.y - dy * scale });
  });
  svg.addEventListener("pointerup", (evt) => {
    if (!drag) return;  // a press that began on a room's vertex handle (rooms.js drags it)
    const moved = drag.moved;
    drag = null;
    if (!moved && state.map) onMapClick(evt);
  });
  $("#reset-view").addEventListener("click", () => state.home && setView({ ...state.home, scene: state.scene }));
}

function mode() { return document.querySelector("input[name=mode]:checked").value; }

function queryZ() {
  const f = state.floors && state.floors.length > 1 ? state.floors[state.floor] : null;
  return (f ? f.floor_z : (state.map.meta.floor_z || 0)) + 1.0;
}

async function onMapClick(evt) {
  const [x, y] = toWorld(evt);
  const target = evt.target.closest ? evt.target.closest("[data-vertex-id]") : null;
  if (state.roomsUi && state.roomsUi.onClick([x, y])) return;  // editing rooms
  if (mode() === "start") {
    state.start = [x, y, queryZ()];
    marker("start", x, y);
    say(`start at (${x.toFixed(2)}, ${y.toFixed(2)})`);
    return;
  }
  if (mode() === "goal") {
    if (target) $("#goal-text").value = target.dataset.vertexId;
    return plan();
  }
  marker("point", x, y);
  const points = [[x, y, queryZ()]];
  try {
    const [reg, obj] = await Promise.all([
      api("POST", `/v1/scenes/${state.scene}/regions`, { points, probabilities: true }),
      api("POST", `/v1/scenes/${state.scene}/objects`, { points }),
    ]);
    showPointAnswer(points[0], reg, obj);
  } catch (e) { say(e.message, true); }
}

function marker(kind, x, y) {
  const old = document.querySelector(`#map .marker.${kind}`);
  if (old) old.remove();
  el("circle", { cx: x, cy: -y, r: 0.1, class: `marker ${kind}` }, state.layers.overlay);
}

function showPointAnswer(point, reg, obj) {
  const [x, y] = point;
  const box = $("#answer");
  box.replaceChildren();
  // null outside every room: the answer's reason says why (issue 25)
  const region = (reg.region ? reg.region[0] : reg.labels[reg.index[0]]) ??
    `no room (${reg.reason ? reg.reason[0] : "outside"})`;
  const p = html("p", undefined, box);
  p.id = "point-answer";
  p.dataset.region = region;
  p.dataset.vertex = reg.vertex[0] == null ? "" : String(reg.vertex[0]);
  p.dataset.point = JSON.stringify(point);
  p.textContent = `(${x.toFixed(2)}, ${y.toFixed(2)}): ${region}` +
    (reg.vertex[0] != null ? ` — vertex ${reg.vertex[0]}` : "") + `, confidence ${reg.confidence[0].toFixed(3)}`;
  const t = html("table", undefined, box);
  reg.labels.forEach((lab, i) => {
    const tr = html("tr", undefined, t);
    const td = html("td", undefined, tr);
    const sw = html("span", undefined, td); sw.className = "swatch"; sw.style.background = regionColor(lab);
    td.append(lab);
    html("td", reg.probabilities ? reg.probabilities[0][i].toFixed(3) : "", tr);
  });
  html("p", `object: ${obj.object[0] ?? "none"} (score ${obj.score[0].toFixed(3)}, background ${obj.background_score[0].toFixed(3)})`, box);
}

// --- localize (text or image) ----------------------------------------------------------------
async function localize(ev) {
  ev.preventDefault();
  const text = $("#query-text").value.trim();
  const file = $("#query-image").files[0];
  const body = { heatmap: true, top_k: 200 };
  if (file) body.image_base64 = await new Promise((ok) => {
    const r = new FileReader(); r.onload = () => ok(String(r.result).split(",")[1]); r.readAsDataURL(file);
  });
  else if (text) body.text = text;
  else return;
  try {
    const res = await api("POST", `/v1/scenes/${state.scene}/localize`, body);
    drawLocalize(res);
  } catch (e) { say(e.message, true); }
}

function drawLocalize(res) {
  const heat = state.layers.heat;
  heat.replaceChildren();
  const ov = state.layers.overlay;
  ov.querySelectorAll(".cluster").forEach((c) => c.remove());
  const h = res.heatmap;
  if (h) {
    for (let iy = 0; iy < h.height; iy++) for (let ix = 0; ix < h.width; ix++) {
      const v = h.values[iy][ix];
      if (v == null) continue;
      const x = h.origin[0] + ix * h.resolution, y = h.origin[1] + iy * h.resolution;
      el("rect", { x, y: -(y + h.resolution), width: h.resolution, height: h.resolution,
        fill: `hsl(${(1 - v) * 240}, 90%, 50%)`, "fill-opacity": 0.05 + 0.55 * v * v, class: "heat" }, heat);
    }
  }
  res.clusters.forEach((c, i) => {
    el("rect", { x: c.bbox_min[0], y: -c.bbox_max[1], width: Math.max(c.bbox_max[0] - c.bbox_min[0], 0.05),
      height: Math.max(c.bbox_max[1] - c.bbox_min[1], 0.05), class: "cluster", "data-cluster": i }, ov);
  });
  const box = $("#answer");
  box.replaceChildren();
  const p = html("p", `"${res.query}": ${res.clusters.length} cluster(s)${res.view_region ? `, view region ${res.view_region}` : ""}`, box);
  p.id = "localize-answer";
  const t = html("table", undefined, box);
  res.clusters.forEach((c, i) => {
    const tr = html("tr", undefined, t);
    html("td", `#${i} ${c.region || ""}`, tr);
    html("td", `${c.score.toFixed(3)} (${c.n_points})`, tr);
  });
}

// --- plan ------------------------------------------------------------------------------------
async function plan() {
  const goalText = $("#goal-text").value.trim();
  if (!state.start || !goalText) { say("pick a start (plan: start, click) and a goal (vertex id, text or click)"); return; }
  const goal = /^\d+$/.test(goalText) ? Number(goalText) : goalText;
  try {
    const res = await api("POST", `/v1/scenes/${state.scene}/plan`, { start: state.start, goal });
    state.planStart = state.start;
    drawPlan(res);
  } catch (e) { say(e.message, true); }
}

function drawPlan(res) {
  const ov = state.layers.overlay;
  ov.querySelectorAll(".route, .waypoint").forEach((c) => c.remove());
  document.querySelectorAll("#map .route-vertex").forEach((c) => c.classList.remove("route-vertex"));
  // a route across storeys: the stretch on the storey shown (the others are a floor switch away)
  const here = (w) => w.floor === null || w.floor === undefined || !state.floors || state.floors.length < 2 || w.floor === state.floor;
  const pts = res.waypoints.filter(here).map((w) => `${w.x},${-w.y}`).join(" ");
  el("polyline", { points: pts, class: "route", "data-route": res.route.map((s) => s.id).join(",") }, ov);
  res.waypoints.forEach((w, i) => {
    if (!here(w)) return;
    el("circle", { cx: w.x, cy: -w.y, r: 0.06, class: "waypoint", "data-waypoint": i,
      fill: w.region ? regionColor(w.region) : "#999" }, ov);
  });
  for (const s of res.route) {
    const shape = document.querySelector(`#map [data-vertex-id="${s.id}"]`);
    if (shape) shape.classList.add("route-vertex");
  }
  const box = $("#answer");
  box.replaceChildren();
  const p = html("p", `route ${res.route.map((s) => `${s.class} (${s.id})`).join(" → ")}; length ${res.length.toFixed(2)} m, ${res.waypoints.length} waypoints`, box);
  p.id = "plan-answer";
  p.dataset.start = JSON.stringify(state.planStart);
  p.dataset.length = String(res.length);
}

// --- live events -----------------------------------------------------------------------------
function follow(id) {
  if (state.events) state.events.close();
  const es = new EventSource(`/v1/scenes/${id}/events`);
  state.events = es;
  es.addEventListener("hello", (m) => {
    const d = JSON.parse(m.data);
    for (const r of d.robots || []) state.robots.set(r.robot, r);
    for (const j of d.jobs || []) jobLine(j);
    drawRobots();
    document.body.dataset.events = "open";
  });
  es.addEventListener("robot", (m) => { const r = JSON.parse(m.data); state.robots.set(r.robot, r); drawRobots(); });
  es.addEventListener("job", (m) => { jobLine(JSON.parse(m.data)); });
  es.addEventListener("map", async (m) => {
    const d = JSON.parse(m.data);
    if (d.change === "deleted") { say(`scene ${id} was deleted`); es.close(); await loadScenes(); return; }
    say(`map revision ${d.revision}`);
    await loadMap(id); await loadScenes(); await showSceneInfo(id);
    if (!state.rooms.dirty) await state.roomsUi.load(id);
  });
  es.onerror = () => { document.body.dataset.events = "reconnecting"; };
}

function drawRobots() {
  if (!state.layers) return;
  const g = state.layers.robots;
  g.replaceChildren();
  const list = $("#robots");
  list.replaceChildren();
  for (const r of state.robots.values()) {
    el("circle", { cx: r.position[0], cy: -r.position[1], r: 0.16, class: "robot", "data-robot": r.robot }, g);
    const t = el("text", { x: r.position[0] + 0.2, y: -r.position[1] }, g);
    t.textContent = r.robot;
    const li = html("li", `${r.robot}: ${r.region} (${r.position.map((v) => v.toFixed(2)).join(", ")})`, list);
    li.dataset.robot = r.robot;
  }
}

// --- start -----------------------------------------------------------------------------------
async function openScene(id) {
  const url = new URL(location.href);
  if (state.scene !== null && state.scene !== id) { url.searchParams.delete("floor"); state.floor = 0; }
  state.scene = id; state.start = null; state.robots = new Map();
  url.searchParams.set("scene", id); history.replaceState(null, "", url);
  document.querySelectorAll("#scenes tr").forEach((tr) => tr.classList.toggle("current", tr.dataset.sceneId === id));
  say(`loading ${id}…`);
  try {
    await loadMap(id);
    await state.roomsUi.load(id);
    await showSceneInfo(id);
    follow(id);
    say(`${id}: ${state.map.vertices.length} vertices, ${state.map.edges.length} edges`);
    document.body.dataset.scene = id;
  } catch (e) { say(e.message, true); }
}

async function main() {
  const tok = $("#token");
  tok.value = token();
  tok.addEventListener("change", () => sessionStorage.setItem("topofield-token", tok.value));
  $("#build-form").addEventListener("submit", submitBuild);
  $("#query-form").addEventListener("submit", localize);
  $("#plan-button").addEventListener("click", plan);
  $("#floor-switch").addEventListener("change", (ev) => switchFloor(Number(ev.target.value)).catch((e) => say(e.message, true)));
  state.roomsUi = installRooms({ api, el, html, say, state, toWorld, regionColor, followJob, jobLine });
  installPanZoom();
  try {
    const scenes = await loadScenes();
    const wanted = new URL(location.href).searchParams.get("scene");
    if (wanted) await openScene(wanted);
    else if (scenes.length) await openScene(scenes[0].scene_id);
    else say("no scenes yet: build one");
  } catch (e) { say(e.message, true); }
}

main();
