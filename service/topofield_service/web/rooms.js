// Room editing on the map: the scene's region layout (GET/PUT /v1/scenes/{id}/regions.json)
// drawn as polygons; select a room, drag its vertices, double-click an edge to add a vertex
// or a vertex to remove it, rename, merge two rooms, split one by a line, save (which starts
// the rebuild that uses the layout). World frame as in app.js: metres, drawn at (x, -y).

// --- geometry (pure) -------------------------------------------------------------------------
export function signedArea(poly) {
  let a = 0;
  for (let i = 0; i < poly.length; i++) {
    const [x0, y0] = poly[i], [x1, y1] = poly[(i + 1) % poly.length];
    a += x0 * y1 - x1 * y0;
  }
  return a / 2;
}

export function contains(poly, [x, y]) {
  let inside = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [xi, yi] = poly[i], [xj, yj] = poly[j];
    if ((yi > y) !== (yj > y) && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}

function ccw(poly) { return signedArea(poly) < 0 ? [...poly].reverse() : poly; }

function scaleOf(...polys) {
  let m = 0;
  for (const p of polys) for (const [x, y] of p) m = Math.max(m, Math.abs(x), Math.abs(y), 1);
  return m;
}

// drop vertices where the boundary goes straight on (and repeated ones)
export function simplify(poly, eps) {
  let out = poly;
  for (let changed = true; changed && out.length > 3;) {
    changed = false;
    for (let i = 0; i < out.length; i++) {
      const a = out[(i + out.length - 1) % out.length], b = out[i], c = out[(i + 1) % out.length];
      const cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
      const same = Math.hypot(b[0] - a[0], b[1] - a[1]) <= eps;
      const len = Math.hypot(c[0] - a[0], c[1] - a[1]) || 1;
      if (same || Math.abs(cross) / len <= eps) { out = out.filter((_, k) => k !== i); changed = true; break; }
    }
  }
  return out;
}

// The part of poly on the left of the directed line a -> b (Sutherland-Hodgman, one plane).
export function clipLeft(poly, a, b) {
  const side = (p) => (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
  const out = [];
  for (let i = 0; i < poly.length; i++) {
    const p = poly[i], q = poly[(i + 1) % poly.length];
    const sp = side(p), sq = side(q);
    if (sp >= 0) out.push(p);
    if ((sp >= 0) !== (sq >= 0)) {
      const t = sp / (sp - sq);
      out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
    }
  }
  return out;
}

// Split poly by the line through a and b: [left, right], or null when the line misses it.
export function splitByLine(poly, a, b) {
  const eps = 1e-9 * scaleOf(poly);
  const left = simplify(clipLeft(poly, a, b), eps), right = simplify(clipLeft(poly, b, a), eps);
  if (left.length < 3 || right.length < 3) return null;
  if (Math.abs(signedArea(left)) < 1e-4 || Math.abs(signedArea(right)) < 1e-4) return null;
  return [left, right];
}

// The union of two rooms that share (part of) a wall and do not overlap: their edges split at
// each other's vertices, the shared pieces (opposite directions once both run
// counter-clockwise) cancel, and the rest is walked as one loop. Throws when the rooms share
// no wall or overlap.
export function mergePolygons(p, q) {
  p = ccw(p); q = ccw(q);
  const eps = 1e-7 * scaleOf(p, q);
  const near = (u, v) => Math.abs(u[0] - v[0]) <= eps && Math.abs(u[1] - v[1]) <= eps;
  const cuts = (poly, other) => {
    const segs = [];
    for (let i = 0; i < poly.length; i++) {
      const a = poly[i], b = poly[(i + 1) % poly.length];
      const dx = b[0] - a[0], dy = b[1] - a[1], len2 = dx * dx + dy * dy;
      const ts = [];
      for (const v of other) {
        const t = ((v[0] - a[0]) * dx + (v[1] - a[1]) * dy) / len2;
        if (t <= 0 || t >= 1) continue;
        const dist = Math.abs(dx * (v[1] - a[1]) - dy * (v[0] - a[0])) / Math.sqrt(len2);
        if (dist <= eps) ts.push(t);
      }
      ts.sort((s, t) => s - t);
      let prev = a;
      for (const t of ts) { const m = [a[0] + t * dx, a[1] + t * dy]; segs.push([prev, m]); prev = m; }
      segs.push([prev, b]);
    }
    return segs;
  };
  const crosses = (a, b, c, d) => {
    const o = (p1, p2, p3) => (p2[0] - p1[0]) * (p3[1] - p1[1]) - (p2[1] - p1[1]) * (p3[0] - p1[0]);
    const d1 = o(c, d, a), d2 = o(c, d, b), d3 = o(a, b, c), d4 = o(a, b, d);
    const tol = eps * scaleOf(p, q);
    return d1 * d2 < 0 && d3 * d4 < 0 && [d1, d2, d3, d4].every((v) => Math.abs(v) > tol);
  };
  const sp = cuts(p, q), sq = cuts(q, p);
  for (const [a, b] of sp) for (const [c, d] of sq) if (crosses(a, b, c, d)) throw new Error("the rooms overlap: move their walls together first");
  let shared = 0;
  const keep = (mine, theirs) => mine.filter(([a, b]) => {
    const hit = theirs.some(([c, d]) => near(a, d) && near(b, c));
    if (hit) shared++;
    return !hit;
  });
  const edges = [...keep(sp, sq), ...keep(sq, sp)];
  if (shared === 0) throw new Error("the rooms share no wall");
  const loops = [];
  const used = new Array(edges.length).fill(false);
  for (let s = 0; s < edges.length; s++) {
    if (used[s]) continue;
    const loop = [];
    let k = s;
    while (k >= 0 && !used[k]) {
      used[k] = true; loop.push(edges[k][0]);
      const end = edges[k][1];
      k = edges.findIndex((e, j) => !used[j] && near(e[0], end));
    }
    loops.push(loop);
  }
  loops.sort((a, b) => Math.abs(signedArea(b)) - Math.abs(signedArea(a)));
  const out = simplify(loops[0], eps);
  if (out.length < 3) throw new Error("the merged room is degenerate");
  return out;
}

// --- the editor ------------------------------------------------------------------------------
export function installRooms(ctx) {
  const { api, el, html, say, state, toWorld, regionColor, followJob } = ctx;
  const $ = (s) => document.querySelector(s);
  const rooms = { layout: null, selected: null, tool: null, line: [], dirty: false, missing: false };
  state.rooms = rooms;

  const editing = () => $("#rooms-edit").checked && rooms.layout !== null;
  const region = (id) => rooms.layout.regions.find((r) => r.id === id);
  const mark = (dirty = true) => { rooms.dirty = dirty; $("#rooms-save").disabled = !dirty; };

  async function load(sceneId) {
    rooms.layout = null; rooms.selected = null; rooms.tool = null; rooms.missing = false; mark(false);
    try {
      rooms.layout = await api("GET", `/v1/scenes/${sceneId}/regions.json`);
    } catch (e) {
      rooms.missing = true;  // a scene built before bundles kept their layout (a 404)
    }
    draw(); panel();
  }

  function panel() {
    const info = $("#rooms-info");
    if (!rooms.layout) { info.textContent = rooms.missing ? "This scene keeps no region layout." : ""; }
    else {
      const sel = rooms.selected !== null ? region(rooms.selected) : null;
      info.textContent = `${rooms.layout.regions.length} rooms` + (sel ? ` — selected: ${sel.label} (${sel.id}), ${sel.polygon.length} vertices` : "") +
        (rooms.tool === "merge" ? " — click the room to merge into it" : "") +
        (rooms.tool === "split" ? ` — click ${2 - rooms.line.length} point(s) of the cutting line` : "");
      if (sel && document.activeElement !== $("#room-name")) $("#room-name").value = sel.label;
    }
    for (const b of document.querySelectorAll("#rooms-tools button:not(#rooms-save)")) b.disabled = !editing() || rooms.selected === null;
    $("#rooms-edit").disabled = !rooms.layout;
    const list = $("#room-list");
    list.replaceChildren();
    for (const r of (rooms.layout || { regions: [] }).regions) {
      const li = html("li", `${r.label} (${r.id})`, list);
      li.dataset.regionId = String(r.id);
      if (r.id === rooms.selected) li.classList.add("current");
      li.addEventListener("click", () => { if (editing()) { rooms.selected = r.id; draw(); panel(); } });
    }
  }

  function draw() {
    const layer = state.layers && state.layers.rooms;
    if (!layer) return;
    layer.replaceChildren();
    // the vertex handles above everything else on the map (objects, entrances, robots)
    const svg = document.querySelector("#map");
    const top = svg.querySelector("#layer-room-handles") || el("g", { id: "layer-room-handles" }, svg);
    top.replaceChildren();
    svg.classList.toggle("editing", editing());
    svg.classList.toggle("has-layout", rooms.layout !== null);
    if (!rooms.layout) return;
    // a building: the rooms of the storey shown (those whose height range holds its floor)
    const f = state.floors && state.floors.length > 1 ? state.floors[state.floor] : null;
    const onStorey = (r) => !f || r.z_min == null || r.z_max == null || (r.z_min <= f.floor_z + 0.5 && f.floor_z + 0.5 < r.z_max);
    for (const r of rooms.layout.regions) {
      if (!onStorey(r)) continue;
      const color = regionColor(r.label);
      const poly = el("polygon", { points: r.polygon.map(([x, y]) => `${x},${-y}`).join(" "),
        fill: color, stroke: color, class: "room" }, layer);
      poly.dataset.regionId = String(r.id);
      poly.dataset.label = r.label;
      poly.dataset.polygon = JSON.stringify(r.polygon);
      if (r.id === rooms.selected) poly.classList.add("selected");
      if (editing()) {
        const [cx, cy] = centroid(r.polygon);
        const t = el("text", { x: cx, y: -cy, class: "room-label" }, layer);
        t.textContent = r.label;
      }
      if (editing() && r.id === rooms.selected) {
        r.polygon.forEach(([x, y], i) => {
          const h = el("circle", { cx: x, cy: -y, r: 0.09, class: "handle" }, top);
          h.dataset.regionId = String(r.id);
          h.dataset.vertexIndex = String(i);
          h.addEventListener("pointerdown", (evt) => startDrag(evt, r, i));
        });
      }
    }
    if (rooms.tool === "split") for (const [x, y] of rooms.line) el("circle", { cx: x, cy: -y, r: 0.07, class: "cut" }, top);
  }

  function centroid(poly) {
    return [poly.reduce((s, p) => s + p[0], 0) / poly.length, poly.reduce((s, p) => s + p[1], 0) / poly.length];
  }

  function startDrag(evt, r, i) {
    evt.stopPropagation(); evt.preventDefault();
    const x0 = evt.clientX, y0 = evt.clientY;
    let moved = false;
    const move = (e) => {
      moved = moved || Math.abs(e.clientX - x0) + Math.abs(e.clientY - y0) > 2;
      if (moved) { r.polygon[i] = toWorld(e); mark(); draw(); }
    };
    const up = (e) => {
      window.removeEventListener("pointermove", move); window.removeEventListener("pointerup", up);
      if (moved) { r.polygon[i] = toWorld(e); mark(); draw(); panel(); }
    };
    window.addEventListener("pointermove", move);
    window.addEventListener("pointerup", up);
  }

  function distanceToBoundary(poly, [x, y]) {
    let best = Infinity;
    poly.forEach((a, i) => {
      const b = poly[(i + 1) % poly.length];
      const dx = b[0] - a[0], dy = b[1] - a[1];
      const t = Math.max(0, Math.min(1, ((x - a[0]) * dx + (y - a[1]) * dy) / (dx * dx + dy * dy || 1)));
      best = Math.min(best, Math.hypot(a[0] + t * dx - x, a[1] + t * dy - y));
    });
    return best;
  }

  function addVertex(r, [x, y]) {
    // on the edge nearest the double-click
    let best = 0, bestD = Infinity, at = null;
    r.polygon.forEach((a, i) => {
      const b = r.polygon[(i + 1) % r.polygon.length];
      const dx = b[0] - a[0], dy = b[1] - a[1];
      const t = Math.max(0, Math.min(1, ((x - a[0]) * dx + (y - a[1]) * dy) / (dx * dx + dy * dy || 1)));
      const p = [a[0] + t * dx, a[1] + t * dy];
      const d = Math.hypot(p[0] - x, p[1] - y);
      if (d < bestD) { bestD = d; best = i; at = p; }
    });
    r.polygon.splice(best + 1, 0, at);
    mark(); draw(); panel();
  }

  function removeVertex(r, i) {
    if (r.polygon.length <= 3) { say("a room keeps at least 3 vertices", true); return; }
    r.polygon.splice(i, 1);
    mark(); draw(); panel();
  }

  function handEdited(r) { delete r.name_method; delete r.name_confidence; }

  // a click on the map while editing: select, merge into, or a point of the cutting line
  function onClick(point) {
    if (!editing()) return false;
    if (rooms.tool === "split") {
      rooms.line.push(point);
      if (rooms.line.length === 2) {
        const r = region(rooms.selected);
        const parts = splitByLine(r.polygon, rooms.line[0], rooms.line[1]);
        rooms.tool = null;
        const line = rooms.line; rooms.line = [];
        if (!parts) { say("the line does not cut the selected room in two", true); }
        else {
          r.polygon = parts[0]; handEdited(r);
          const id = Math.max(...rooms.layout.regions.map((q) => q.id)) + 1;
          rooms.layout.regions.push({ id, label: `${r.label} 2`, polygon: parts[1], z_min: r.z_min ?? null, z_max: r.z_max ?? null });
          say(`split ${r.label} along (${line[0].map((v) => v.toFixed(2))}) → (${line[1].map((v) => v.toFixed(2))})`);
          mark();
        }
      }
      draw(); panel();
      return true;
    }
    const hit = rooms.layout.regions.find((r) => contains(r.polygon, point));
    if (rooms.tool === "merge") {
      rooms.tool = null;
      const r = region(rooms.selected);
      if (hit && hit.id !== r.id) {
        try {
          r.polygon = mergePolygons(r.polygon, hit.polygon); handEdited(r);
          rooms.layout.regions = rooms.layout.regions.filter((q) => q.id !== hit.id);
          say(`merged ${hit.label} (${hit.id}) into ${r.label} (${r.id})`);
          mark();
        } catch (e) { say(e.message, true); }
      } else say("click another room to merge", true);
      draw(); panel();
      return true;
    }
    if ((hit ? hit.id : null) === rooms.selected) return true;  // no redraw (a double-click's clicks)
    rooms.selected = hit ? hit.id : null;
    draw(); panel();
    return true;
  }

  async function save() {
    if (!rooms.layout) return;
    const seconds = Number($("#rooms-seconds").value);
    const q = seconds > 0 ? `?max_seconds=${seconds}` : "";
    const body = { regions: rooms.layout.regions.map((r) => {
      const out = { id: r.id, label: r.label, polygon: r.polygon };
      for (const k of ["z_min", "z_max", "name_method", "name_confidence"]) if (r[k] != null) out[k] = r[k];
      return out;
    }), meta: rooms.layout.meta || {} };
    try {
      const res = await api("PUT", `/v1/scenes/${state.scene}/regions.json${q}`, body);
      mark(false);
      document.body.dataset.roomsSaved = String(res.revision);
      say(`saved ${res.regions} rooms (revision ${res.revision})${res.job ? `; rebuild job ${res.job.id}` : ""}`);
      if (res.job) { ctx.jobLine(res.job); followJob(res.job.id); }
    } catch (e) { say(e.message, true); }
  }

  // double-click inside the selected room or near its walls (whatever is drawn there: an
  // entrance, an object) adds a vertex on the nearest edge; on a vertex it removes it
  document.querySelector("#map").addEventListener("dblclick", (evt) => {
    if (!editing() || rooms.selected === null) return;
    const r = region(rooms.selected), p = toWorld(evt);
    const onVertex = r.polygon.findIndex(([x, y]) => Math.hypot(x - p[0], y - p[1]) < 0.14);
    if (onVertex >= 0) removeVertex(r, onVertex);
    else if (contains(r.polygon, p) || distanceToBoundary(r.polygon, p) < 0.3) addVertex(r, p);
  });
  $("#rooms-edit").addEventListener("change", () => { rooms.tool = null; rooms.line = []; draw(); panel(); });
  $("#room-rename").addEventListener("click", () => {
    const r = region(rooms.selected), name = $("#room-name").value.trim();
    if (!name) { say("a room needs a name", true); return; }
    r.label = name; handEdited(r); regionColor(name); mark(); draw(); panel();
  });
  $("#room-merge").addEventListener("click", () => { rooms.tool = "merge"; panel(); });
  $("#room-split").addEventListener("click", () => { rooms.tool = "split"; rooms.line = []; panel(); });
  $("#room-delete").addEventListener("click", () => {
    if (rooms.layout.regions.length <= 1) { say("a layout keeps at least one room", true); return; }
    rooms.layout.regions = rooms.layout.regions.filter((q) => q.id !== rooms.selected);
    rooms.selected = null; mark(); draw(); panel();
  });
  $("#rooms-save").addEventListener("click", save);
  return { load, draw, onClick, editing };
}
