// The live page of `ptbd web`: one server-sent-event stream of snapshots (/events), drawn
// into one card per bed. Read-only; nothing is sent back. No library: this file is all.
"use strict";

const cards = new Map();
const seen = new Map();

function fmt(v, digits, unit) {
  if (v === null || v === undefined) return { text: "-", missing: true };
  if (typeof v === "object") return { text: "- " + v.missing, missing: true };
  return { text: v.toFixed(digits) + (unit ? " " + unit : ""), missing: false };
}

function put(el, v, digits, unit) {
  const f = fmt(v, digits, unit);
  el.textContent = f.text;
  el.classList.toggle("missing", f.missing);
}

function card(id) {
  let c = cards.get(id);
  if (!c) {
    c = document.getElementById("bed").content.firstElementChild.cloneNode(true);
    c.dataset.bed = id;
    c.querySelector(".id").textContent = id;
    document.getElementById("beds").appendChild(c);
    cards.set(id, c);
  }
  return c;
}

function trace(c, points) {
  const svg = c.querySelector("svg");
  const w = 600, h = 240;
  if (points.length === 0) {
    svg.querySelector(".pt").setAttribute("points", "");
    svg.querySelector(".pa").setAttribute("points", "");
    return;
  }
  const end = Math.max(60, points[points.length - 1][0]);
  const top = Math.max(10, Math.ceil(Math.max(...points.map((p) => Math.max(p[1], p[2]))) / 10) * 10);
  const x = (t) => ((t - (end - 60)) / 60) * w;
  const y = (v) => h - (v / top) * (h - 10);
  const line = (i) => points.map((p) => x(p[0]).toFixed(1) + "," + y(p[i]).toFixed(1)).join(" ");
  svg.querySelector(".pt").setAttribute("points", line(1));
  svg.querySelector(".pa").setAttribute("points", line(2));
  const axes = svg.querySelector(".axes");
  axes.replaceChildren();
  const label = (text, lx, ly, anchor) => {
    const t = document.createElementNS("http://www.w3.org/2000/svg", "text");
    t.setAttribute("x", lx); t.setAttribute("y", ly);
    t.setAttribute("font-size", "12"); t.setAttribute("fill", "#6b7580");
    t.setAttribute("text-anchor", anchor);
    t.textContent = text;
    axes.appendChild(t);
  };
  label(top + " km/h", 4, 14, "start");
  label((end - 60).toFixed(0) + " s", 4, h - 4, "start");
  label(end.toFixed(0) + " s", w - 4, h - 4, "end");
}

function draw(b) {
  const c = card(b.id);
  const state = b.state || "?";
  const s = c.querySelector(".state");
  s.textContent = state;
  s.className = "state " + state;
  const history = seen.get(b.id) || [];
  if (history[history.length - 1] !== state) history.push(state);
  seen.set(b.id, history);
  c.querySelector(".seen").textContent = history.join(" → ");
  c.querySelector(".run").textContent =
    (b.run_id ? "run " + b.run_id : "no run") +
    (b.schedule ? " · " + b.schedule + " at " + b.rated_power_kw.toFixed(0) + " kW" : "");
  c.querySelector(".daemon").textContent = "daemon " + (b.daemon_alive ? "alive" : "gone") +
    (b.status ? "" : " · no status reply from the service");
  const time = c.querySelector(".time");
  put(time, b.test_time_s, 1, "s");
  if (b.duration_s && typeof b.test_time_s === "number") time.textContent += " of " + b.duration_s.toFixed(0) + " s";
  put(c.querySelector(".target"), b.target_kmh, 1, "km/h");
  put(c.querySelector(".actual"), b.actual_kmh, 1, "km/h");
  put(c.querySelector(".gradient"), b.gradient_percent, 2, "%");
  const pedals = c.querySelector(".pedals");
  put(pedals, b.accelerator, 2);
  if (typeof b.accelerator === "number") pedals.textContent = "accelerator " + b.accelerator.toFixed(2) + " · brake " + b.brake.toFixed(2);
  const torque = c.querySelector(".torque");
  put(torque, b.shaft_torque_nm, 0, "N·m");
  if (typeof b.shaft_speed_rad_s === "number") torque.textContent += " at " + b.shaft_speed_rad_s.toFixed(1) + " rad/s";
  const work = c.querySelector(".work");
  put(work, b.system_work_kwh, 3, "kWh");
  if (typeof b.work_ratio === "number") work.textContent += " (" + b.work_ratio.toFixed(3) + " of the reference)";
  put(c.querySelector(".reference"), b.reference_kwh, 3, "kWh so far");
  put(c.querySelector(".soc"), b.soc_percent, 1, "%");
  put(c.querySelector(".missed"), b.missed_deadlines, 0);
  trace(c, b.trace);
  const list = c.querySelector(".alerts");
  list.replaceChildren();
  for (const [items, kind] of [[b.alarms, "alarm"], [b.warnings, "warning"]]) {
    for (const text of items) {
      const li = document.createElement("li");
      li.className = kind;
      li.textContent = (kind === "warning" ? "warning " : "") + text;
      list.appendChild(li);
    }
  }
  c.querySelector(".alerts-none").textContent =
    b.alarms.length + b.warnings.length === 0 ? (b.status ? "none" : "unknown: no status reply") : "";
  const r = c.querySelector(".result");
  r.replaceChildren();
  if (b.last_result) {
    const l = b.last_result;
    const head = document.createElement("b");
    head.textContent = "Last result: run " + l.run_id + " " + l.state + " · ";
    const verdict = document.createElement("span");
    verdict.className = l.valid ? "valid" : "invalid";
    verdict.textContent = l.valid ? "VALID" : "INVALID";
    r.append(head, verdict);
    const more = document.createElement("span");
    more.textContent =
      (l.system_work_kwh != null ? " · system work " + l.system_work_kwh.toFixed(3) + " kWh" : "") +
      (l.work_ratio != null ? " (" + l.work_ratio.toFixed(3) + " of the reference)" : "") +
      (l.invalid_reasons.length ? " · " + l.invalid_reasons.join("; ") : "");
    r.append(more);
    if (l.report) {
      const a = document.createElement("a");
      a.href = l.report;
      a.textContent = " report.html";
      r.append(" ·", a);
    } else {
      const d = document.createElement("span");
      d.className = "dim";
      d.textContent = " · report in " + l.directory + " on the daemon's host";
      r.append(d);
    }
  } else {
    r.textContent = "No result yet.";
    r.classList.add("dim");
  }
}

const conn = document.getElementById("conn");
const source = new EventSource("events");
source.onopen = () => { conn.textContent = "live"; conn.classList.remove("lost"); };
source.onerror = () => { conn.textContent = "connection to ptbd web lost: retrying"; conn.classList.add("lost"); };
source.onmessage = (e) => {
  const snap = JSON.parse(e.data);
  document.getElementById("none").hidden = snap.beds.length > 0;
  for (const b of snap.beds) draw(b);
};
