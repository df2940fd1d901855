// The aisle dashboard: the layout once from /v1/layout, then live state from the
// Server-Sent Events of /v1/stream (EventSource reconnects by itself and gets a fresh
// snapshot). No build step, no dependencies.
"use strict";

const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");
const state = {
  layout: null, nodes: {}, robots: [], humans: [], racks: {}, counters: {},
  orders: new Map(), events: [], services: new Map(), simMs: 0,
};
let view = { scale: 20, ox: 20, oy: 20, maxY: 0 };

function px(x, y) { return [view.ox + x * view.scale, view.oy + (view.maxY - y) * view.scale]; }

const resourceXY = new Map();
function nodeXY(resource) {
  // A node id, or "a|b" for a lane: its midpoint. Memoised: plans name the same few
  // hundred resources over and over, and each is looked up on every frame.
  let xy = resourceXY.get(resource);
  if (xy !== undefined) return xy;
  const ns = resource.split("|").map((p) => state.nodes[p]).filter(Boolean);
  xy = ns.length
    ? [ns.reduce((s, n) => s + n.x, 0) / ns.length, ns.reduce((s, n) => s + n.y, 0) / ns.length]
    : null;
  resourceXY.set(resource, xy);
  return xy;
}

async function loadLayout() {
  const layout = await (await fetch("/v1/layout")).json();
  state.layout = layout;
  for (const n of layout.nodes) state.nodes[n.id] = n;
  for (const r of layout.racks) state.racks[r.id] = { id: r.id, node: r.node, carried_by: "" };
  const xs = layout.nodes.map((n) => n.x), ys = layout.nodes.map((n) => n.y);
  const w = Math.max(...xs) - Math.min(...xs) || 1, h = Math.max(...ys) - Math.min(...ys) || 1;
  view.scale = Math.min((canvas.width - 40) / w, (canvas.height - 40) / h);
  view.ox = 20 - Math.min(...xs) * view.scale;
  view.maxY = Math.max(...ys);
  view.oy = 20;
  resourceXY.clear();
  floor = drawFloor();
  draw();
}

const KIND_COLOUR = { station: "#8e24aa", queue: "#ce93d8", charger: "#aed581", entry: "#ffb74d" };
const MODE_COLOUR = {
  busy: "#1565c0", free: "#4fc3f7", idle: "#9e9e9e", interrupted: "#fb8c00",
  failed: "#e53935", decommissioned: "#212121",
};

function polyline(points, colour, width, dash) {
  if (points.length < 2) return;
  ctx.save();
  ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.setLineDash(dash || []);
  ctx.beginPath();
  points.forEach(([x, y], i) => { const [a, b] = px(x, y); i ? ctx.lineTo(a, b) : ctx.moveTo(a, b); });
  ctx.stroke();
  ctx.restore();
}

let floor = null;
function drawFloor() {
  // What never moves (lanes, stations, queues, chargers, goal zones), drawn once onto a
  // canvas of its own that every frame starts from.
  const layer = document.createElement("canvas");
  layer.width = canvas.width; layer.height = canvas.height;
  const g = layer.getContext("2d"), s = view.scale, layout = state.layout;
  g.strokeStyle = "#e0e0e0"; g.lineWidth = 1;
  g.beginPath();
  for (const [a, b] of layout.lanes) {
    const na = state.nodes[a], nb = state.nodes[b];
    if (!na || !nb) continue;
    const [x1, y1] = px(na.x, na.y), [x2, y2] = px(nb.x, nb.y);
    g.moveTo(x1, y1); g.lineTo(x2, y2);
  }
  g.stroke();
  for (const n of layout.nodes) {
    const colour = KIND_COLOUR[n.kind];
    if (!colour) continue;
    const [x, y] = px(n.x, n.y);
    g.fillStyle = colour; g.fillRect(x - s * 0.3, y - s * 0.3, s * 0.6, s * 0.6);
  }
  g.strokeStyle = "#2e7d32";
  for (const id of layout.human_goals) {
    const n = state.nodes[id]; if (!n) continue;
    const [x, y] = px(n.x, n.y);
    g.strokeRect(x - s * 0.4, y - s * 0.4, s * 0.8, s * 0.8);
  }
  return layer;
}

function draw() {
  const layout = state.layout;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!layout) return;
  const s = view.scale;
  ctx.drawImage(floor, 0, 0);
  ctx.fillStyle = "#c9a46a";
  for (const rack of Object.values(state.racks)) {
    const n = state.nodes[rack.node];
    if (rack.carried_by || !n) continue;
    const [x, y] = px(n.x, n.y);
    ctx.fillRect(x - s * 0.35, y - s * 0.35, s * 0.7, s * 0.7);
  }
  // Every robot's route in one path: one stroke instead of one per robot.
  ctx.strokeStyle = "rgba(21,101,192,0.35)"; ctx.lineWidth = 2;
  ctx.beginPath();
  for (const r of state.robots) {
    if (!r.plan || !r.plan.resources) continue;
    let first = true;
    for (const resource of r.plan.resources) {
      const xy = nodeXY(resource);
      if (!xy) continue;
      const [a, b] = px(xy[0], xy[1]);
      if (first) { ctx.moveTo(a, b); first = false; } else ctx.lineTo(a, b);
    }
  }
  ctx.stroke();
  ctx.lineWidth = 1;
  const safety = layout.safety || {};
  ctx.font = "10px sans-serif";
  for (const h of state.humans) {
    const [x, y] = px(h.x, h.y);
    [["region3", "rgba(255,235,59,0.18)"], ["region2", "rgba(255,152,0,0.20)"],
     ["region1", "rgba(229,57,53,0.25)"]].forEach(([k, c]) => {
      ctx.fillStyle = c; ctx.beginPath(); ctx.arc(x, y, (safety[k] || 1) * s, 0, 2 * Math.PI); ctx.fill();
    });
    polyline(h.plan.map(nodeXY).filter(Boolean), "#2e7d32", 2, [6, 4]);
    if (h.hir) for (const p of h.hir.paths) {
      polyline(p.nodes.map(nodeXY).filter(Boolean), `rgba(123,31,162,${0.2 + 0.8 * p.probability})`, 2, [2, 3]);
    }
    ctx.fillStyle = h.deviating ? "#c62828" : "#2e7d32";
    ctx.beginPath(); ctx.arc(x, y, s * 0.3, 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#000"; ctx.fillText(h.id, x + s * 0.4, y - s * 0.4);
  }
  for (const r of state.robots) {
    const [x, y] = px(r.x, r.y);
    ctx.fillStyle = MODE_COLOUR[r.mode] || "#607d8b";
    ctx.beginPath(); ctx.arc(x, y, s * 0.35, 0, 2 * Math.PI); ctx.fill();
    if (r.carried_rack) {
      ctx.strokeStyle = "#8d6e63"; ctx.lineWidth = 2;
      ctx.strokeRect(x - s * 0.42, y - s * 0.42, s * 0.84, s * 0.84); ctx.lineWidth = 1;
    }
    if (r.motion === "safety_stop" || r.motion === "blocked") {
      ctx.strokeStyle = "#e53935"; ctx.beginPath(); ctx.arc(x, y, s * 0.5, 0, 2 * Math.PI); ctx.stroke();
    }
  }
  // Labels last, so that no robot hides another one's name.
  ctx.fillStyle = "#000";
  for (const r of state.robots) {
    const [x, y] = px(r.x, r.y);
    ctx.fillText(r.id, x + s * 0.4, y + s * 0.6);
  }
}

function text(tag, content, cls) {
  const el = document.createElement(tag); el.textContent = content; if (cls) el.className = cls; return el;
}

function renderOrders() {
  const body = document.querySelector("#orders tbody");
  const rows = [...state.orders.values()]
    .sort((a, b) => (a.created_at < b.created_at ? 1 : a.created_at > b.created_at ? -1 : 0))
    .slice(0, 40);
  body.replaceChildren(...rows.map((o) => {
    const tr = document.createElement("tr");
    tr.append(text("td", o.id), text("td", o.status + (o.cancel_requested ? " (cancel requested)" : ""), "st-" + o.status),
      text("td", o.robot || ""), text("td", o.sku ? `${o.sku} ×${o.quantity}` : o.rack), text("td", o.station || ""));
    return tr;
  }));
}

function renderHumans() {
  const box = document.getElementById("humans");
  box.replaceChildren(...state.humans.map((h) => {
    const div = document.createElement("div"); div.className = "human";
    const instr = h.instruction ? `${h.instruction.kind}${h.instruction.reason ? ": " + h.instruction.reason : ""}` : "no instruction";
    div.append(text("b", h.id + " "), text("span", `${h.activity}, ${instr}`));
    if (h.deviating) div.append(text("span", " deviating", "deviating"));
    if (h.hir && h.hir.goals.length) {
      const goals = h.hir.goals.slice().sort((a, b) => b.probability - a.probability)
        .map((g) => `${g.goal} ${(100 * g.probability).toFixed(0)}%`).join(", ");
      div.append(text("div", "predicted goals: " + goals));
    }
    return div;
  }));
}

function renderServices() {
  const list = document.getElementById("services");
  list.replaceChildren(...[...state.services.values()].map((s) => {
    const names = s.instances.map((i) => i.instance).join(", ");
    const li = text("li", `${s.service} ${s.alive ? "up" : "down"}${names ? " (" + names + ")" : ""}`, s.alive ? "ok" : "bad");
    li.dataset.service = s.service;
    return li;
  }));
}

function describe(e) {
  const d = e.data || {};
  const who = [...e.robots, ...e.humans].join(" ");
  const extra = d.cause ? d.cause.replace("REPLAN_CAUSE_", "").toLowerCase() : d.station || d.reason || d.detail || "";
  return `${(e.sim_ms / 1000).toFixed(1)} s  ${e.kind}  ${who}  ${extra}`;
}

function renderEvents() {
  const list = document.getElementById("events");
  list.replaceChildren(...state.events.slice(0, 60).map((e) => text("li", describe(e))));
}

function renderHeader() {
  document.getElementById("clock").textContent = `sim ${(state.simMs / 1000).toFixed(1)} s`;
  const c = state.counters;
  document.getElementById("counters").textContent = c && "robot_deliveries" in c
    ? `deliveries ${c.robot_deliveries} · worker tasks ${c.human_deliveries} · encounters ${c.encounters} · collisions ${c.collisions}`
    : "";
}

let pending = false;
function redraw() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => { pending = false; draw(); renderHeader(); });
}

function setWorld(world) {
  for (const r of world.racks) state.racks[r.id] = r;
  state.counters = world.counters || {};
}

function connect() {
  const source = new EventSource("/v1/stream");
  const conn = document.getElementById("conn");
  source.onopen = () => { conn.textContent = "live"; conn.className = "ok"; };
  source.onerror = () => { conn.textContent = "reconnecting…"; conn.className = "bad"; };
  source.addEventListener("snapshot", (m) => {
    const d = JSON.parse(m.data);
    state.simMs = d.sim_ms; state.robots = d.robots; state.humans = d.humans;
    setWorld(d.world);
    state.orders = new Map(d.orders.map((o) => [o.id, o]));
    state.events = d.events;
    state.services = new Map((d.services || []).map((s) => [s.service, s]));
    renderServices(); renderOrders(); renderHumans(); renderEvents(); redraw();
  });
  source.addEventListener("robots", (m) => {
    const d = JSON.parse(m.data); state.robots = d.robots; state.simMs = d.sim_ms; redraw();
  });
  source.addEventListener("humans", (m) => {
    const d = JSON.parse(m.data); state.humans = d.humans; renderHumans(); redraw();
  });
  source.addEventListener("world", (m) => { setWorld(JSON.parse(m.data)); redraw(); });
  source.addEventListener("order", (m) => {
    const o = JSON.parse(m.data);
    state.orders.set(o.id, o); renderOrders();
  });
  source.addEventListener("service", (m) => {
    const s = JSON.parse(m.data); state.services.set(s.service, s); renderServices();
  });
  source.addEventListener("event", (m) => {
    state.events.unshift(JSON.parse(m.data)); state.events.length = Math.min(state.events.length, 200);
    renderEvents();
  });
}

document.getElementById("token").value = sessionStorage.getItem("aisle-token") || "";
document.getElementById("orderform").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const what = document.getElementById("rack").value.trim();
  const station = document.getElementById("station").value.trim();
  const token = document.getElementById("token").value.trim();
  sessionStorage.setItem("aisle-token", token);
  const body = what.toUpperCase().startsWith("SKU") ? { sku: what, quantity: 1 } : { rack: what };
  if (station) body.station = station;
  const msg = document.getElementById("formmsg");
  const response = await fetch("/v1/orders", {
    method: "POST",
    headers: { "Content-Type": "application/json", Authorization: `Bearer ${token}`, "Idempotency-Key": crypto.randomUUID() },
    body: JSON.stringify(body),
  });
  const data = await response.json().catch(() => ({}));
  msg.textContent = response.ok ? `accepted ${data.id}` : `${response.status}: ${data.message || data.detail}`;
});

loadLayout().then(connect);
