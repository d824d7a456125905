// diverwatch topside dashboard. Plain JavaScript and canvas, no libraries, nothing from the
// network but this server. Data: GET /api/snapshot once, then GET /api/events (server-sent
// events read through fetch, so that the token travels in the Authorization header and never
// in a URL). Writes: POST /api/ack with a supervisor token.
"use strict";

// Canonical 12 joints (services/core/src/layout.rs), COCO body order.
const JOINTS = ["left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
  "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle"];
const BONES = [[0, 1], [0, 2], [2, 4], [1, 3], [3, 5], [0, 6], [1, 7], [6, 7], [6, 8], [8, 10], [7, 9], [9, 11]];
// COCO-17 puts the 12 body joints at indices 5..16.
const COCO_OFFSET = 5;
// The translational channels drop the root joint (left hip): joint order of the 11 x 3 channels.
const TRANS_JOINTS = JOINTS.filter((_, i) => i !== 6);
const G = 15, DELTA = 7;
const HISTORY_S = 30; // seconds of IMU rows and predictions kept per diver
const STATE_NAMES = { UNKNOWN: "UNKNOWN", SWIMMING: "SWIMMING", NOT_SWIMMING: "NOT SWIMMING", LOST: "LOST", STALE: "STALE" };
const COLORS = ["#4cc9f0", "#f72585", "#b5e48c", "#ffd166", "#c77dff", "#ff9f1c", "#2ec4b6", "#e76f51", "#a8dadc", "#f4a261", "#90be6d", "#ffffff"];

const robots = new Map(); // robot -> {el, divers: Map(track -> diver), health: Map(stage -> {ev}), led}
const alerts = new Map(); // alert_id -> event
let clockOffsetMs = 0; // server_ms - Date.now()
let token = sessionStorage.getItem("diverwatch-token") || "";
let whoami = null;

const $ = (sel, root = document) => root.querySelector(sel);

function authHeaders() {
  return token ? { Authorization: "Bearer " + token } : {};
}

function fmtAge(s) {
  if (!isFinite(s)) return "";
  if (s < 60) return s.toFixed(0) + " s";
  const m = Math.floor(s / 60);
  return m + " min " + Math.floor(s - 60 * m) + " s";
}

function serverNow() {
  return Date.now() + clockOffsetMs;
}

// ---------- model: apply events ----------

function robot(name) {
  let r = robots.get(name);
  if (!r) {
    const el = $("#robot-template").content.firstElementChild.cloneNode(true);
    $(".robot-name", el).textContent = name;
    el.dataset.robot = name;
    $("#robots").appendChild(el);
    $("#empty").hidden = true;
    r = { name, el, divers: new Map(), health: new Map() };
    robots.set(name, r);
  }
  return r;
}

function diver(r, track) {
  let d = r.divers.get(track);
  if (!d) {
    const el = $("#diver-template").content.firstElementChild.cloneNode(true);
    el.id = "diver-" + r.name + "-" + track;
    const tile = $(".tile", el);
    tile.id = "tile-" + r.name + "-" + track;
    $(".tile-diver", el).textContent = "diver " + track;
    const strip = $(".strip", el);
    for (let i = 0; i < G; i++) {
      const c = document.createElement("div");
      c.className = "cell";
      strip.appendChild(c);
    }
    const list = [...r.divers.keys(), track].sort((a, b) => a - b);
    const at = list.indexOf(track);
    const box = $(".divers", r.el);
    box.insertBefore(el, box.children[at] || null);
    d = { robot: r.name, track, el, state: null, stateRx: 0, prediction: null, preds: [], pose3d: null, pose2d: null,
      rows: [], rowDt: 0.1, layout: null, imuMode: "joints", yaw: 0.6, dirty: true };
    $(".imu", el).addEventListener("click", () => { d.imuMode = d.imuMode === "joints" ? "channels" : "joints"; d.dirty = true; });
    dragToTurn($(".skeleton", el), d);
    r.divers.set(track, d);
  }
  return d;
}

function apply(ev) {
  const r = robot(ev.robot);
  switch (ev.topic) {
    case "state": {
      const d = diver(r, ev.track);
      d.state = ev.msg;
      d.stateRx = ev.rx_ms;
      d.dirty = true;
      break;
    }
    case "prediction": {
      const d = diver(r, ev.track);
      d.prediction = ev.msg;
      d.preds.push({ t: ev.msg.header.capture_ns / 1e9, p: ev.msg.probabilities[1] });
      const tEnd = d.preds[d.preds.length - 1].t;
      while (d.preds.length && d.preds[0].t < tEnd - HISTORY_S) d.preds.shift();
      d.dirty = true;
      break;
    }
    case "pose3d": { const d = diver(r, ev.track); d.pose3d = ev.msg; d.dirty = true; break; }
    case "pose2d": { const d = diver(r, ev.track); d.pose2d = ev.msg; d.pose2dRx = ev.rx_ms; d.dirty = true; break; }
    case "imu": {
      const d = diver(r, ev.track);
      const m = ev.msg;
      if (d.layout !== m.layout || (d.lastEnd !== undefined && m.end_ns <= d.lastEnd - m.n * m.dt * 1e9)) d.rows = [];
      d.layout = m.layout;
      d.rowDt = m.dt;
      const k = m.rows.length;
      // Row i of this message ends (k - 1 - i) steps before the window's end.
      m.rows.forEach((row, i) => {
        const t = (m.end_ns - (k - 1 - i) * m.dt * 1e9);
        if (d.lastEnd === undefined || t > d.lastEnd - 1e6) d.rows.push({ t, v: row });
      });
      d.lastEnd = m.end_ns;
      const keep = Math.round(HISTORY_S / m.dt);
      if (d.rows.length > keep) d.rows.splice(0, d.rows.length - keep);
      d.dirty = true;
      break;
    }
    case "frame": r.frame = ev.msg; break;
    case "led": {
      const led = $(".led", r.el);
      led.dataset.color = ev.msg.color;
      led.dataset.blink = String(ev.msg.blink);
      break;
    }
    case "health": r.health.set(ev.stage, ev); r.healthDirty = true; break;
    case "alert": alerts.set(ev.msg.alert_id, ev); alarmDirty = true; historyDirty = true; setTimeout(refreshWebhooks, 500); break;
    case "ack": refreshAcks(); break;
  }
  if (ev.topic === "state") alarmDirty = true;
}

// ---------- drawing ----------

function drawTile(d) {
  const tile = $(".tile", d.el);
  const s = d.state;
  if (!s) return;
  tile.dataset.state = s.state;
  tile.dataset.sinceNs = String(s.since_ns);
  $(".tile-state", d.el).textContent = STATE_NAMES[s.state] || s.state;
  $(".tile-reason", d.el).textContent = s.reason + (s.alert_latched ? " — ALERT LATCHED" : "");
}

function drawTime(d) {
  const s = d.state;
  if (!s) return;
  // Time in state on the robot's clock at the last state message, plus the wall time since.
  const atMsg = (s.header.capture_ns - s.since_ns) / 1e9;
  const since = Math.max(0, (serverNow() - d.stateRx) / 1000);
  $(".tile-time", d.el).textContent = "for " + fmtAge(Math.max(0, atMsg + since));
}

function drawModel(d) {
  const p = d.prediction;
  if (!p) return;
  const conf = p.probabilities[p.label];
  $(".model-name", d.el).textContent = "model " + p.model;
  $(".confidence", d.el).textContent = (p.label === 1 ? "swimming" : "not swimming") + " " + (100 * conf).toFixed(0) + " %";
}

// "still for 12 s": seconds since a window prediction last called the diver moving.
function stillText(e) {
  const s = e.seconds_since_moving;
  if (s === null || s === undefined) return "never seen moving";
  return s < 1 ? "moving" : "still for " + fmtAge(s);
}

// The evidence meter: the decision rule's statistic as a fraction of its alarm threshold.
function drawEvidence(d) {
  const e = d.state && d.state.evidence;
  const box = $(".evidence", d.el);
  box.hidden = !e;
  if (!e) return;
  const frac = e.threshold > 0 ? Math.min(1, Math.max(0, e.statistic / e.threshold)) : 0;
  const text = e.rule === "evidence"
    ? e.statistic.toFixed(1) + " of " + e.threshold.toFixed(1) + " nats to alarm (evidence rule)"
    : "newest votes not swimming: " + e.statistic.toFixed(0) + ", alarm at " + e.threshold.toFixed(0) + " (paper's rule)";
  const still = stillText(e);
  const m = $(".evidence-meter", d.el);
  m.value = frac;
  m.textContent = (100 * frac).toFixed(0) + " %"; // shown where meter is not supported
  m.setAttribute("aria-label", "diver " + d.track + ": evidence of a stop");
  m.setAttribute("aria-valuetext", (100 * frac).toFixed(0) + " % of the alarm threshold: " + text + "; " + still);
  m.title = text;
  box.dataset.rule = e.rule;
  box.dataset.still = String(e.seconds_since_moving >= 1);
  $(".evidence-text", d.el).textContent = text;
  $(".evidence-still", d.el).textContent = still;
}

function drawStrip(d) {
  const preds = d.state ? d.state.recent_predictions : [];
  const cells = $(".strip", d.el).children;
  const off = G - preds.length;
  for (let i = 0; i < G; i++) {
    const c = cells[i];
    const v = i >= off ? preds[i - off] : undefined;
    if (v === undefined) delete c.dataset.p; else c.dataset.p = String(v);
    c.textContent = v === undefined ? "" : String(v);
    c.classList.toggle("before", i < DELTA);
    c.classList.toggle("pivot", i === DELTA);
    c.classList.toggle("after", i > DELTA);
  }
  // p(swimming) over time.
  const cv = $(".pswim", d.el), g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  g.strokeStyle = "#2a3542";
  g.beginPath(); g.moveTo(0, cv.height / 2); g.lineTo(cv.width, cv.height / 2); g.stroke();
  if (d.preds.length > 1) {
    const t1 = d.preds[d.preds.length - 1].t, t0 = t1 - HISTORY_S;
    g.strokeStyle = "#4cc9f0";
    g.beginPath();
    d.preds.forEach((q, i) => {
      const x = (q.t - t0) / HISTORY_S * cv.width, y = (1 - q.p) * (cv.height - 4) + 2;
      if (i) g.lineTo(x, y); else g.moveTo(x, y);
    });
    g.stroke();
  }
  g.fillStyle = "#8b98a5";
  g.font = "10px sans-serif";
  g.fillText("p(swimming), last " + HISTORY_S + " s", 4, 10);
}

function drawCamera(d, r) {
  const cv = $(".camera", d.el), g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  const fw = (r.frame && r.frame.width) || (d.pose2d ? 640 : 0), fh = (r.frame && r.frame.height) || (d.pose2d ? 360 : 0);
  if (!fw || !fh) { g.fillStyle = "#8b98a5"; g.fillText("no camera frames", 8, 16); return; }
  const s = Math.min(cv.width / fw, cv.height / fh), ox = (cv.width - fw * s) / 2, oy = (cv.height - fh * s) / 2;
  g.fillStyle = "#05080b";
  g.fillRect(ox, oy, fw * s, fh * s);
  g.strokeStyle = "#2a3542";
  g.strokeRect(ox, oy, fw * s, fh * s);
  const p = d.pose2d;
  const fresh = p && (serverNow() - d.pose2dRx) < 1500;
  if (!fresh) { g.fillStyle = "#8b98a5"; g.font = "11px sans-serif"; g.fillText("diver not in view", ox + 8, oy + 16); return; }
  const kp = p.keypoints;
  const off = p.layout === "coco17" ? COCO_OFFSET : 0;
  const pt = (i) => kp[i + off];
  g.strokeStyle = "#ffd166"; g.lineWidth = 1;
  const [x0, y0, x1, y1] = p.bbox;
  g.strokeRect(ox + x0 * s, oy + y0 * s, (x1 - x0) * s, (y1 - y0) * s);
  if (p.layout === "canonical12" || p.layout === "coco17") {
    g.strokeStyle = "#4cc9f0"; g.lineWidth = 2;
    for (const [a, b] of BONES) {
      const A = pt(a), B = pt(b);
      if (!A || !B || A.confidence <= 0 || B.confidence <= 0) continue;
      g.beginPath(); g.moveTo(ox + A.x * s, oy + A.y * s); g.lineTo(ox + B.x * s, oy + B.y * s); g.stroke();
    }
  }
  for (const k of kp) {
    if (k.confidence <= 0) continue;
    g.fillStyle = "rgba(247,37,133," + Math.max(0.3, Math.min(1, k.confidence)) + ")";
    g.beginPath(); g.arc(ox + k.x * s, oy + k.y * s, 2.5, 0, 2 * Math.PI); g.fill();
  }
  g.fillStyle = "#8b98a5"; g.font = "10px sans-serif";
  g.fillText(fw + " x " + fh + "  score " + p.score.toFixed(2), ox + 4, oy + fh * s - 4);
}

function dragToTurn(cv, d) {
  let x = null;
  cv.addEventListener("pointerdown", (e) => { x = e.clientX; cv.setPointerCapture(e.pointerId); });
  cv.addEventListener("pointermove", (e) => { if (x !== null) { d.yaw += (e.clientX - x) * 0.01; x = e.clientX; d.dirty = true; } });
  cv.addEventListener("pointerup", () => { x = null; });
}

function drawSkeleton(d) {
  const cv = $(".skeleton", d.el), g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  const p = d.pose3d;
  if (!p || !p.joints.length) { g.fillStyle = "#8b98a5"; g.fillText("no 3D pose", 8, 16); return; }
  // Camera frame: x right, y down, z forward. Centre on the joints' mean, turn about the
  // vertical (y) axis by yaw, tilt 0.3 rad, project orthographically.
  const n = p.joints.length;
  const c = [0, 1, 2].map((k) => p.joints.reduce((s, j) => s + j[k], 0) / n);
  const cy = Math.cos(d.yaw), sy = Math.sin(d.yaw), ct = Math.cos(0.3), st = Math.sin(0.3);
  const proj = p.joints.map((j) => {
    const x = j[0] - c[0], y = j[1] - c[1], z = j[2] - c[2];
    const x1 = cy * x + sy * z, z1 = -sy * x + cy * z;
    const y2 = ct * y - st * z1, z2 = st * y + ct * z1;
    return [x1, y2, z2];
  });
  const ext = Math.max(0.5, ...proj.map((q) => Math.max(Math.abs(q[0]), Math.abs(q[1]))));
  const s = (Math.min(cv.width, cv.height) / 2 - 10) / ext;
  const X = (q) => cv.width / 2 + q[0] * s, Y = (q) => cv.height / 2 + q[1] * s;
  // Ground grid hint: the axes.
  g.strokeStyle = "#2a3542"; g.lineWidth = 1;
  g.beginPath(); g.moveTo(0, cv.height / 2); g.lineTo(cv.width, cv.height / 2); g.moveTo(cv.width / 2, 0); g.lineTo(cv.width / 2, cv.height); g.stroke();
  g.lineWidth = 3;
  for (const [a, b] of BONES) {
    if (!proj[a] || !proj[b]) continue;
    const low = (p.confidence[a] || 0) < 0.3 || (p.confidence[b] || 0) < 0.3;
    g.strokeStyle = low ? "#5b6673" : (a % 2 === 0 && b % 2 === 0 ? "#4cc9f0" : (a % 2 === 1 && b % 2 === 1 ? "#f72585" : "#e6edf3"));
    g.beginPath(); g.moveTo(X(proj[a]), Y(proj[a])); g.lineTo(X(proj[b]), Y(proj[b])); g.stroke();
  }
  g.fillStyle = "#8b98a5"; g.font = "10px sans-serif";
  g.fillText(p.source.replace("_", " ") + ", " + p.frame + " frame; blue left, pink right", 4, cv.height - 4);
}

function drawImu(d) {
  const cv = $(".imu", d.el), g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  if (!d.rows.length) { g.fillStyle = "#8b98a5"; g.fillText("no pseudo-IMU windows", 8, 16); return; }
  const trans = d.layout === "trans" || d.layout === "both";
  const rot = d.layout === "rot" || d.layout === "both";
  let series = [], unit = "";
  if (d.imuMode === "joints" && trans) {
    for (let j = 0; j < 11; j++) series.push({ name: TRANS_JOINTS[j], color: COLORS[j], f: (v) => Math.hypot(v[3 * j], v[3 * j + 1], v[3 * j + 2]) });
    unit = "|a| per joint, m/s²";
  } else {
    const c = d.rows[0].v.length;
    for (let k = 0; k < c; k++) {
      const isRot = rot && (d.layout === "rot" || k >= 33);
      series.push({ name: isRot ? "rot " + "xyz"[d.layout === "rot" ? k : k - 33] : TRANS_JOINTS[Math.floor(k / 3)] + "." + "xyz"[k % 3],
        color: isRot ? "#ffffff" : COLORS[Math.floor(k / 3) % COLORS.length], f: (v) => v[k] });
    }
    unit = "all " + c + " channels" + (rot ? " (rot in rad/s²)" : ", m/s²");
  }
  const t1 = d.rows[d.rows.length - 1].t, t0 = t1 - HISTORY_S * 1e9;
  let lo = Infinity, hi = -Infinity;
  for (const r of d.rows) for (const s of series) { const y = s.f(r.v); if (isFinite(y)) { lo = Math.min(lo, y); hi = Math.max(hi, y); } }
  if (!(hi > lo)) { hi = lo + 1; }
  const pad = 14, H = cv.height - 2 * pad, W = cv.width - 40;
  const X = (t) => 36 + (t - t0) / (HISTORY_S * 1e9) * W, Y = (y) => pad + (1 - (y - lo) / (hi - lo)) * H;
  g.lineWidth = 1;
  for (const s of series) {
    g.strokeStyle = s.color;
    g.beginPath();
    let prev = null;
    for (const r of d.rows) {
      const y = s.f(r.v);
      // A gap of more than a few steps (a reset upstream) breaks the line.
      if (prev !== null && r.t - prev > 3 * d.rowDt * 1e9) g.moveTo(X(r.t), Y(y)); else if (prev === null) g.moveTo(X(r.t), Y(y)); else g.lineTo(X(r.t), Y(y));
      prev = r.t;
    }
    g.stroke();
  }
  g.fillStyle = "#8b98a5"; g.font = "10px sans-serif";
  g.fillText(hi.toFixed(1), 2, pad + 4);
  g.fillText(lo.toFixed(1), 2, pad + H);
  g.fillText(unit + ", last " + HISTORY_S + " s (click to switch)", 40, 10);
}

function drawHealth(r) {
  const body = $(".health tbody", r.el);
  const now = serverNow();
  const rows = [...r.health.entries()].sort((a, b) => a[0].localeCompare(b[0]));
  body.replaceChildren(...rows.map(([stage, ev]) => {
    const m = ev.msg, age = (now - ev.rx_ms) / 1000;
    const link = age < 2.5 ? "ok" : age < 6 ? "late" : "down";
    const tr = document.createElement("tr");
    tr.dataset.stage = stage;
    const rate = (v) => (typeof v === "number" ? v.toFixed(1) : "–");
    const lat = m.latency_samples ? m.latency_ms_p50.toFixed(1) + " / " + m.latency_ms_p99.toFixed(1) + " ms" : "–";
    const cells = [stage, link, fmtAge(age) + " ago", rate(m.rate_in_hz), rate(m.rate_out_hz), String(m.dropped), lat];
    cells.forEach((t, i) => { const td = document.createElement("td"); td.textContent = t; if (i === 1) td.className = link; tr.appendChild(td); });
    return tr;
  }));
}

// ---------- the alarm ----------

let alarmDirty = true, historyDirty = true;
let audio = null, beeper = null;
const pending = new Set(); // "robot/track" being acknowledged

function latchedDivers() {
  // A diver needs a person while an alert of it is latched, or its state says one is (a
  // topside started after the alert was raised knows it from the state only).
  const out = new Map();
  for (const ev of alerts.values()) {
    if (!ev.latched) continue;
    const k = ev.robot + "/" + ev.msg.track_id;
    if (!out.has(k)) out.set(k, { robot: ev.robot, track: ev.msg.track_id, alerts: [] });
    out.get(k).alerts.push(ev.msg);
  }
  for (const r of robots.values()) for (const d of r.divers.values()) {
    if (!d.state || !d.state.alert_latched) continue;
    const k = r.name + "/" + d.track;
    if (!out.has(k)) out.set(k, { robot: r.name, track: d.track, alerts: [] });
  }
  // An acknowledged alert clears its diver even if an older state message still says latched.
  for (const [k, v] of out) {
    if (v.alerts.length) continue;
    const acked = [...alerts.values()].some((ev) => ev.robot + "/" + ev.msg.track_id === k && ev.msg.status === "acknowledged" && ev.rx_ms >= (robots.get(v.robot).divers.get(v.track)?.stateRx || 0));
    if (acked) out.delete(k);
  }
  return out;
}

function drawAlarm() {
  const need = latchedDivers();
  const box = $("#alarm");
  box.hidden = need.size === 0;
  document.body.dataset.alarm = need.size ? "on" : "off";
  const list = $("#alarm-list");
  list.replaceChildren(...[...need.values()].map((v) => {
    const li = document.createElement("li");
    const what = document.createElement("span");
    what.className = "what";
    const d = robots.get(v.robot)?.divers.get(v.track);
    const kinds = [...new Set(v.alerts.map((a) => a.kind.replace("_", " ")))].join(", ") || (d && d.state ? d.state.state.replace("_", " ").toLowerCase() : "alert");
    const n = v.alerts.length;
    what.textContent = "Diver " + v.track + " on " + v.robot + ": " + kinds.toUpperCase() + (n > 1 ? " (" + n + " alerts latched)" : "");
    const reason = document.createElement("span");
    reason.className = "reason";
    const newest = v.alerts.slice().sort((a, b) => b.raised_ns - a.raised_ns)[0];
    const now = d && d.state ? "now " + (STATE_NAMES[d.state.state] || d.state.state) + (d.state.evidence ? ", " + stillText(d.state.evidence) : "") + ". " : "";
    reason.textContent = newest ? now + "Raised at t = " + (newest.raised_ns / 1e9).toFixed(1) + " s" + (newest.status === "raised" ? ": " + newest.reason : " (" + newest.status + ")") : now + (d && d.state ? d.state.reason : "");
    what.appendChild(reason);
    const b = document.createElement("button");
    b.type = "button";
    b.className = "ack-button";
    b.id = "ack-" + v.robot + "-" + v.track;
    const k = v.robot + "/" + v.track;
    b.disabled = pending.has(k);
    b.textContent = pending.has(k) ? "acknowledging…" : "ACKNOWLEDGE";
    b.addEventListener("click", () => acknowledge(v.robot, v.track));
    li.append(what, b);
    return li;
  }));
  $("#ack-form").hidden = !!(whoami && whoami.role === "supervisor");
  sound(need.size > 0);
}

function ensureAudio() {
  if (!audio) {
    try { audio = new AudioContext(); } catch (e) { audio = null; return; }
  }
  if (audio.state === "suspended") audio.resume();
}

function sound(on) {
  ensureAudio();
  const running = audio && audio.state === "running";
  document.body.dataset.audio = running ? (on ? "alarm" : "on") : "off";
  $("#sound").textContent = running ? (on ? "sound: ALARM" : "sound: ready") : "sound: click to enable";
  if (on && running && !beeper) {
    // Two tones, 0.25 s each, repeated: no audio file needed.
    const gain = audio.createGain();
    gain.gain.value = 0;
    gain.connect(audio.destination);
    const osc = audio.createOscillator();
    osc.type = "square";
    osc.connect(gain);
    osc.start();
    let hi = true;
    const tick = () => {
      const t = audio.currentTime;
      osc.frequency.setValueAtTime(hi ? 880 : 660, t);
      gain.gain.setValueAtTime(0.15, t);
      gain.gain.setValueAtTime(0, t + 0.22);
      hi = !hi;
    };
    tick();
    beeper = { osc, gain, timer: setInterval(tick, 250) };
  } else if (!on && beeper) {
    clearInterval(beeper.timer);
    beeper.osc.stop();
    beeper.gain.disconnect();
    beeper = null;
  }
}

async function acknowledge(robotName, track) {
  const err = $("#ack-error");
  err.hidden = true;
  let t = token;
  const typed = $("#ack-token").value.trim();
  if (typed) t = typed;
  if (!t) { err.textContent = "Acknowledging needs a supervisor token: type it above."; err.hidden = false; $("#ack-token").focus(); return; }
  const k = robotName + "/" + track;
  pending.add(k);
  drawAlarm();
  try {
    const res = await fetch("/api/ack", {
      method: "POST",
      headers: { "Content-Type": "application/json", Authorization: "Bearer " + t },
      body: JSON.stringify({ robot: robotName, track_id: track }),
    });
    const body = await res.json().catch(() => ({}));
    if (!res.ok) {
      pending.delete(k);
      err.textContent = "Not acknowledged (" + res.status + "): " + (body.error || res.statusText);
      err.hidden = false;
    } else {
      if (typed) { signIn(typed); $("#ack-token").value = ""; }
      // The banner clears when the robot's monitor answers with an `acknowledged` alert.
      setTimeout(() => { pending.delete(k); alarmDirty = true; }, 5000);
      refreshAcks();
    }
  } catch (e) {
    pending.delete(k);
    err.textContent = "Not acknowledged: " + e;
    err.hidden = false;
  }
  alarmDirty = true;
}

// ---------- history tables ----------

function fmtClock(ms) {
  return new Date(ms).toLocaleTimeString();
}

function drawHistory() {
  const rows = [...alerts.values()].sort((a, b) => b.rx_ms - a.rx_ms).slice(0, 30);
  $("#alerts-table tbody").replaceChildren(...rows.map((ev) => {
    const a = ev.msg, tr = document.createElement("tr");
    tr.dataset.status = a.status;
    for (const t of [(a.raised_ns / 1e9).toFixed(1) + " s", ev.robot, String(a.track_id), a.kind, a.status, ev.latched ? "yes" : "no", a.reason, a.by || ""]) {
      const td = document.createElement("td"); td.textContent = t; tr.appendChild(td);
    }
    return tr;
  }));
}

async function refreshAcks() {
  try {
    const res = await fetch("/api/acks", { headers: authHeaders() });
    if (!res.ok) return;
    const body = await res.json();
    $("#acks-table tbody").replaceChildren(...body.acks.map((a) => {
      const tr = document.createElement("tr");
      tr.className = "ack-row";
      for (const t of [fmtClock(a.at_ms), a.robot, String(a.track_id), a.kind || "all", a.by, a.alert_ids.join(", ")]) {
        const td = document.createElement("td"); td.textContent = t; tr.appendChild(td);
      }
      return tr;
    }));
  } catch (e) { /* the next event retries */ }
}

// Delivery status of the webhook outbox (topside run with --db); hidden when there is none.
async function refreshWebhooks() {
  try {
    const res = await fetch("/api/webhooks/status?recent=0", { headers: authHeaders() });
    if (!res.ok) { $("#webhooks").hidden = true; return; }
    const body = await res.json();
    $("#webhooks").hidden = body.receivers.length === 0;
    $("#webhooks-table tbody").replaceChildren(...body.receivers.map((w) => {
      const tr = document.createElement("tr");
      tr.dataset.failing = String(w.pending > 0 && w.head_attempts > 0);
      for (const t of [w.name, w.kind || "(not configured)", String(w.pending), String(w.delivered), String(w.failed),
        String(w.head_attempts), w.last_status == null ? "" : String(w.last_status), w.last_error || ""]) {
        const td = document.createElement("td"); td.textContent = t; tr.appendChild(td);
      }
      return tr;
    }));
  } catch (e) { /* the next refresh retries */ }
}
setInterval(refreshWebhooks, 5000);

// ---------- the connection ----------

async function loadSnapshot() {
  const res = await fetch("/api/snapshot", { headers: authHeaders() });
  if (res.status === 401 || res.status === 403) throw new Error("auth");
  if (!res.ok) throw new Error("snapshot " + res.status);
  const snap = await res.json();
  clockOffsetMs = snap.server_ms - Date.now();
  for (const ev of snap.events) apply(ev);
}

function setLink(state, text) {
  document.body.dataset.link = state;
  $("#link").textContent = text;
}

async function connect() {
  for (;;) {
    try {
      await loadSnapshot();
      refreshAcks();
      refreshWebhooks();
      const res = await fetch("/api/events", { headers: { ...authHeaders(), Accept: "text/event-stream" } });
      if (res.status === 401 || res.status === 403) throw new Error("auth");
      if (!res.ok || !res.body) throw new Error("events " + res.status);
      setLink("live", "live");
      const reader = res.body.getReader(), dec = new TextDecoder();
      let buf = "", lagged = false;
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += dec.decode(value, { stream: true });
        let i;
        while ((i = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, i);
          buf = buf.slice(i + 2);
          let event = "message", data = "";
          for (const line of block.split("\n")) {
            if (line.startsWith("event:")) event = line.slice(6).trim();
            else if (line.startsWith("data:")) data += line.slice(5).trim();
          }
          if (event === "lagged") lagged = true;
          else if (event === "message" && data) {
            try { apply(JSON.parse(data)); } catch (e) { console.warn("bad event", e); }
          }
        }
        if (lagged) { lagged = false; await loadSnapshot(); }
      }
      setLink("down", "link lost, reconnecting…");
    } catch (e) {
      if (String(e.message) === "auth") setLink("down", token ? "token refused" : "sign in to view");
      else setLink("down", "no connection, retrying…");
    }
    await new Promise((r) => setTimeout(r, 2000));
  }
}

async function signIn(t) {
  token = t;
  whoami = null;
  if (t) {
    sessionStorage.setItem("diverwatch-token", t);
    const res = await fetch("/api/whoami", { headers: authHeaders() }).catch(() => null);
    if (res && res.ok) whoami = await res.json();
  } else {
    sessionStorage.removeItem("diverwatch-token");
  }
  $("#who").textContent = whoami ? whoami.name + " (" + whoami.role + ")" : (t ? "token refused" : "not signed in");
  $("#signout").hidden = !t;
  alarmDirty = true;
}

// ---------- the frame loop ----------

let lastSlow = 0;
function frame(ts) {
  for (const r of robots.values()) {
    for (const d of r.divers.values()) {
      if (d.dirty) {
        d.dirty = false;
        drawTile(d); drawModel(d); drawEvidence(d); drawStrip(d); drawCamera(d, r); drawSkeleton(d); drawImu(d);
      }
    }
  }
  if (alarmDirty) { alarmDirty = false; drawAlarm(); }
  if (historyDirty) { historyDirty = false; drawHistory(); }
  if (ts - lastSlow > 250) {
    lastSlow = ts;
    for (const r of robots.values()) { drawHealth(r); for (const d of r.divers.values()) { drawTime(d); if (!d.pose2d || serverNow() - d.pose2dRx > 1500) drawCamera(d, r); } }
  }
  requestAnimationFrame(frame);
}

document.addEventListener("DOMContentLoaded", () => {
  // Browsers start audio only after a user gesture on the page.
  for (const ev of ["pointerdown", "keydown"]) document.addEventListener(ev, () => { ensureAudio(); alarmDirty = true; });
  $("#signin").addEventListener("submit", (e) => { e.preventDefault(); signIn($("#token").value.trim()); $("#token").value = ""; });
  $("#signout").addEventListener("click", () => signIn(""));
  $("#ack-form").addEventListener("submit", (e) => e.preventDefault());
  signIn(token);
  setInterval(() => { alarmDirty = true; }, 1000);
  requestAnimationFrame(frame);
  connect();
});
