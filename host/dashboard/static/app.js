// The dashboard page: one WebSocket, JSON state + JPEG images in, JSON requests out. No build step.
"use strict";

const KIND_FULL = 0, KIND_ZOOM = 1, KIND_MASK = 2;
const $ = (id) => document.getElementById(id);
const live = { hello: null, state: null, frames: 0, images: {}, notices: [], drawn: [], drawing: false, picked: null,
  start: null, zone: null };  // zone: the keep-out circle being dragged ({x, y, r} sensor px)
// Obstacles by source (the rig's file, the operator's zones, any other list of circles): one colour each.
const OBSTACLE_COLORS = { file: "#92400e", "keep-out": "#ea580c" }, OTHER_OBSTACLES = "#b91c1c";
window.cellbot = live;  // for people poking at the page (and the browser test)

let socket = null;

function connect() {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  socket = new WebSocket(`${scheme}//${location.host}/ws${location.search}`);
  socket.binaryType = "arraybuffer";
  socket.onopen = () => setBadge($("connection"), "live", "ok");
  socket.onclose = () => { setBadge($("connection"), "disconnected: retrying", "warn"); setTimeout(connect, 1000); };
  socket.onmessage = (event) => {
    if (typeof event.data === "string") onJson(JSON.parse(event.data));
    else onImage(new Uint8Array(event.data));
  };
}

function send(request) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(request));
  else logLine("not connected: request not sent", false);
}

function onJson(msg) {
  if (msg.type === "hello") onHello(msg);
  else if (msg.type === "notice") { live.notices.push(msg); logLine(`${msg.op}: ${msg.text}`, msg.ok); }
  else if (msg.type === "state") { live.state = msg; render(); }
}

function onImage(bytes) {
  const blob = new Blob([bytes.subarray(1)], { type: "image/jpeg" });
  const kind = bytes[0];
  createImageBitmap(blob).then((bitmap) => {
    if (live.images[kind]) live.images[kind].close();
    live.images[kind] = bitmap;
    if (kind === KIND_FULL) live.frames += 1;
    drawImages();
  });
}

function onHello(hello) {
  live.hello = hello;
  $("rig").textContent = hello.rig + (hello.simulated ? " (simulated)" : "");
  $("shape").innerHTML = hello.shapes.map((s) => `<option>${s}</option>`).join("");
  $("controller").innerHTML = hello.mpc_modes.map((m) => `<option>${m}</option>`).join("");
  $("controller-why").textContent = `the controller node runs ${hello.controller} between jobs; ` +
    `model: ${hello.model || "none in the rig file"}`;
  for (const [name, value] of Object.entries(hello.detector)) if ($(name)) $(name).value = value;
  for (const [name, input] of Object.entries(hello.detector_inputs)) {  // bounds from the settings' definitions
    const el = $(name);
    if (!el) continue;
    if (input.min !== null) el.min = input.min;
    if (input.max !== null) el.max = input.max;
    el.step = input.step;
    el.title = input.doc;
  }
  showToml(hello.detector);
  $("online").checked = hello.online;
}

// ---- rendering ---------------------------------------------------------------------------

function setBadge(el, text, cls) { el.textContent = text; el.className = "badge " + (cls || ""); }
function fmt(x, digits = 2) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }
function rows(table, pairs) {
  table.innerHTML = pairs.map(([k, v, cls]) => `<tr><td>${k}</td><td class="${cls || ""}">${v}</td></tr>`).join("");
}

function render() {
  const s = live.state;
  const sup = s.supervisor;
  if (sup) setBadge($("supervisor"), sup.safe ? `SAFE STOP: ${sup.reason}` : "running", sup.safe ? "warn" : "ok");
  const fw = s.firmware;
  if (fw) {
    const on = fw.link === "connected" && fw.state === "ACTIVE";
    setBadge($("fw-badge"), fw.link !== "connected" ? `driver ${fw.link}` : on ? "FIELD ON" : `field off (${fw.state})`,
      on ? "ok" : "off");
    rows($("firmware"), [["link", fw.link], ["state", fw.state], ["fault", fw.fault],
      ["uptime", fmt(fw.uptime_ms / 1000, 1) + " s"], ["field", `${fmt(fw.frequency_hz)} Hz, ${fmt(fw.heading_rad)} rad, A ${fmt(fw.amplitude)}`],
      ["nacks", fw.nacks], ["detail", fw.detail || "–"]]);
    rows($("counters"), Object.entries(fw.counters || {}).map(([group, values]) =>
      [group, Object.entries(values).map(([k, v]) => `${k} ${v}`).join(" · ")]));
  }
  const stop = s.stop;
  $("stop-status").textContent = !stop ? "" : stop.confirmed
    ? `STOP confirmed by the firmware (state ${stop.state}) after ${stop.latency_ms} ms`
    : "STOP sent: waiting for the firmware's STATUS…";
  const c = s.command;
  const off = c && c.amplitude === 0;  // field off is amplitude 0 (FieldRequest)
  rows($("command"), c ? [["from", `${c.source} ${c.reason ? "(" + c.reason + ")" : ""}`],
    ["f", off ? "field off" : `${fmt(c.frequency_hz)} Hz`], ["heading", off ? "–" : `${fmt(c.heading_rad)} rad`],
    ["amplitude", off ? "–" : fmt(c.amplitude)]] : [["", "no command yet"]]);
  const d = s.disturbance;
  $("disturbance").textContent = !d ? "" : d.mean
    ? `${d.gp ? "GP" : "linear model"} disturbance at this command: x ${fmt(d.mean[0])} ± ${fmt(d.std[0])}, ` +
      `y ${fmt(d.mean[1])} ± ${fmt(d.std[1])} ${d.unit}`
    : `disturbance: ${d.why}`;
  rows($("nodes"), Object.entries(s.nodes).map(([name, n]) => [name,
    `${n.state} · ${n.loop_hz === null ? "no heartbeat" : fmt(n.loop_hz, 0) + " Hz"}${n.detail ? " · " + n.detail : ""}` +
    (n.deadline_misses ? ` · ${n.deadline_misses} deadline misses` : "") + (n.priority ? ` · ${n.priority}` : ""),
    n.deadline_misses ? "state-silent" : "state-" + n.state]));
  const job = s.job;
  $("job").textContent = !job ? "no workflow job yet" : `job ${job.kind} ${job.job_id}: ${job.state}` +
    (job.total ? ` ${job.k}/${job.total}` : "") + (job.error ? ` (${job.error})` : "") + (job.log_path ? ` · ${job.log_path}` : "");
  $("workflow-why").textContent = `model for Track and Iterate: ${s.model || "none (set [control] model)"}` +
    (s.iterating ? " · iterating: tracking, then refitting" : "");
  $("workflow").querySelector("[data-step=iterate]").disabled = s.iterating;
  const p = s.path;
  $("path-info").textContent = p ? `tracking ${p.name}: ${p.t_s} s of ${p.lap_s} s${p.closed ? " per lap" : ""}` : "no path playing";
  const r = s.recording;
  $("record").textContent = r.on ? "Stop video" : "Record video";
  if (r.files.length) $("record-info").textContent = `${r.on ? "recording" : "recorded"} ${r.frames} frames: ${r.files.join(", ")}`;
  if (s.image.width_px) $("image-info").textContent = `frame ${s.image.seq}, ${s.image.width_px} x ${s.image.height_px} px, ` +
    `${live.frames} images received`;
  const det = s.detection;
  $("zoom-info").textContent = det ? (det.found ? `found at (${fmt(det.x_px, 1)}, ${fmt(det.y_px, 1)}) px, quality ${fmt(det.quality)}`
    : `lost for ${det.lost_frames} frames`) + ` · mask: ${(s.mask_blobs || []).length} blob(s) accepted` : "";
  renderVision(s.vision);
  renderLearning(s.learning);
  if (s.model && !live.checked) { live.checked = true; checkFeasibility(false); }  // the first path shown
  renderFeasibility(s.feasibility);
  renderObstacles(s);
  drawImages();
  drawError();
}

function renderLearning(l) {
  const canvas = $("model-error"), ctx = canvas.getContext("2d"), data = l.model_error_um_s;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  setBadge($("learning-badge"), l.online ? "ON" : "off", l.online ? "ok" : "off");
  if (!l.online) {
    $("learning-info").textContent = (l.job_id ? `job ${l.job_id} does not learn online` : "no tracking job yet") +
      ` · Track learns online when "learn online" is ticked (rig file default: ${live.hello.online ? "on" : "off"})`;
    return;
  }
  const first = data.length ? data[0][1] : null, last = data.length ? data[data.length - 1][1] : null;
  $("learning-info").textContent = `job ${l.job_id} (${l.state}): ${l.learned} samples learned · held-back model error ` +
    (last === null ? "not checked yet" : `${fmt(last, 2)} um/s` + (data.length > 1 ? ` (first check ${fmt(first, 2)})` : ""));
  if (data.length < 2) return;
  const t0 = data[0][0], t1 = data[data.length - 1][0], emax = Math.max(...data.map((d) => d[1])) * 1.1;
  ctx.strokeStyle = "#2563eb"; ctx.lineWidth = 1.5; ctx.beginPath();
  data.forEach(([t, e], i) => {
    const x = (t - t0) / Math.max(t1 - t0, 1e-6) * canvas.width, y = canvas.height * (1 - e / emax);
    i ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
  });
  ctx.stroke();
}

function renderFeasibility(f) {
  const el = $("feasibility");
  if (!f) return;
  const auto = `auto speed ${fmt(f.auto_speed_um_s, 1)} um/s (margin ${f.margin}, top speeds mean less ${f.k_sigma} sigma)`;
  el.className = f.feasible ? "good" : "bad";
  el.textContent = f.feasible
    ? `${f.path} path feasible at ${fmt(f.speed_um_s, 1)} um/s over ${fmt(f.length_um, 0)} um · ${auto}`
    : `${f.path} path INFEASIBLE at ${fmt(f.speed_um_s, 1)} um/s: needs ${fmt(f.problem.needed_um_s, 1)} um/s along ` +
      `${fmt(f.problem.direction_deg, 0)} deg from ${fmt(f.problem.start_arc_um, 0)} to ${fmt(f.problem.end_arc_um, 0)} um ` +
      `of arc, top speed there ${fmt(f.problem.available_um_s, 1)} um/s (${fmt(100 * f.problem.fraction_of_path, 0)} % of ` +
      `the path too fast) · ${auto}`;
}

function renderObstacles(s) {
  const zones = s.obstacles["keep-out"] || [];
  $("keepout-list").innerHTML = zones.map((z, i) => `<tr><td>zone ${i + 1}</td><td>(${fmt(z.x_um, 0)}, ${fmt(z.y_um, 0)}) um, ` +
    `r ${fmt(z.radius_um, 1)} um</td><td><button data-zone="${i + 1}">Remove</button></td></tr>`).join("");
  for (const button of $("keepout-list").querySelectorAll("button"))
    button.onclick = () => send({ op: "keep_out_remove", number: +button.dataset.zone });
  const file = s.obstacles_file, others = Object.entries(s.obstacles).filter(([k]) => k !== "keep-out");
  $("obstacles-info").textContent = (file.path ? `obstacle file ${file.path}` + (file.problem ? `: ${file.problem}` : "") :
    "no obstacle file ([dashboard] obstacles)") + others.map(([k, v]) => ` · ${v.length} from ${k}`).join("") +
    ` · ${zones.length} keep-out zone(s)`;
}

function renderVision(v) {
  if (!v) { $("vision-applied").textContent = "vision node: no status yet (is it running?)"; return; }
  const t = v.settings, auto = t.threshold === 0 ? `auto (${t.dark_contrast} below the mean)` : t.threshold;
  $("vision-applied").textContent = `vision node applies: threshold ${auto}, blur ${t.blur_px} px, ` +
    `area ${t.min_area_px}-${t.max_area_px} px · target: ` +
    (v.target === "picked" ? `picked at (${v.picked_px.map((x) => fmt(x, 0)).join(", ")})` : "best candidate") +
    (v.request ? ` · last ${v.request}: ${v.ok ? "" : "REFUSED "}${v.text}` : "");
}

function toCanvas(x, y) {
  const im = live.state.image;
  return [(x - im.roi_x) * im.scale, (y - im.roi_y) * im.scale];
}
function fromCanvas(cx, cy) {
  const im = live.state.image;
  return [cx / im.scale + im.roi_x, cy / im.scale + im.roi_y];
}

function polyline(ctx, points, color, width) {
  if (points.length < 2) return;
  ctx.strokeStyle = color; ctx.lineWidth = width; ctx.beginPath();
  points.forEach(([x, y], i) => { const [cx, cy] = toCanvas(x, y); i ? ctx.lineTo(cx, cy) : ctx.moveTo(cx, cy); });
  ctx.stroke();
}

function drawImages() {
  const s = live.state, full = live.images[KIND_FULL];
  const canvas = $("image"), ctx = canvas.getContext("2d");
  if (full && s && s.image.width_px) {
    if (canvas.width !== full.width || canvas.height !== full.height) { canvas.width = full.width; canvas.height = full.height; }
    ctx.drawImage(full, 0, 0);
    polyline(ctx, s.path_px, "#4b5563", 2);
    polyline(ctx, s.trail_px, "#2563eb", 2);
    for (const c of s.candidates || []) {
      const [x, y] = toCanvas(c.x_px, c.y_px);
      ctx.strokeStyle = "#eab308"; ctx.lineWidth = 1; ctx.beginPath(); ctx.arc(x, y, 9, 0, 2 * Math.PI); ctx.stroke();
    }
    const ref = s.reference_px[s.reference_px.length - 1];
    if (ref && s.path_px.length) { const [x, y] = toCanvas(...ref); ctx.fillStyle = "#dc2626"; ctx.fillRect(x - 3, y - 3, 6, 6); }
    const det = s.detection;
    if (det && det.found) {
      const [x, y] = toCanvas(det.x_px, det.y_px), half = s.image.zoom.side * s.image.scale / 2;
      ctx.strokeStyle = "#16a34a"; ctx.lineWidth = 2; ctx.strokeRect(x - half, y - half, 2 * half, 2 * half);
    }
    if (live.start) { const [x, y] = toCanvas(...live.start); ctx.strokeStyle = "#c026d3"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(x - 7, y - 7); ctx.lineTo(x + 7, y + 7); ctx.moveTo(x + 7, y - 7); ctx.lineTo(x - 7, y + 7); ctx.stroke(); }
    if (live.picked) { const [x, y] = toCanvas(...live.picked); ctx.fillStyle = "#eab308"; ctx.fillRect(x - 4, y - 4, 8, 8); }
    polyline(ctx, live.drawn, "#c026d3", 2);
    drawObstacles(ctx, s);
  }
  for (const [kind, id] of [[KIND_ZOOM, "zoom"], [KIND_MASK, "mask"]]) {
    const bitmap = live.images[kind];
    if (bitmap) $(id).getContext("2d").drawImage(bitmap, 0, 0, 192, 192);
  }
}

function circle(ctx, x_px, y_px, r_px, color, dashed) {
  const [x, y] = toCanvas(x_px, y_px);
  ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.setLineDash(dashed ? [5, 4] : []);
  ctx.beginPath(); ctx.arc(x, y, r_px * live.state.image.scale, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
}

function drawObstacles(ctx, s) {
  for (const [source, circles] of Object.entries(s.obstacles)) {
    const color = OBSTACLE_COLORS[source] || OTHER_OBSTACLES;
    for (const c of circles) circle(ctx, c.x_px, c.y_px, c.radius_px, color, false);
    for (const polygon of s.obstacle_polygons[source] || []) polyline(ctx, [...polygon, polygon[0]], color, 2);
  }
  if (live.zone) circle(ctx, live.zone.x, live.zone.y, live.zone.r, OBSTACLE_COLORS["keep-out"], true);
  ctx.setLineDash([6, 4]); polyline(ctx, s.plan_px, "#0d9488", 2); ctx.setLineDash([]);
}

function drawError() {
  const canvas = $("error"), ctx = canvas.getContext("2d"), data = live.state.error_um;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (data.length < 2) { $("error-info").textContent = "no reference yet: start a path"; return; }
  const t0 = data[0][0], t1 = data[data.length - 1][0], emax = Math.max(1, ...data.map((d) => d[1]));
  ctx.strokeStyle = "#dc2626"; ctx.lineWidth = 1.5; ctx.beginPath();
  data.forEach(([t, e], i) => {
    const x = (t - t0) / Math.max(t1 - t0, 1e-6) * canvas.width, y = canvas.height * (1 - e / emax);
    i ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
  });
  ctx.stroke();
  const last = data[data.length - 1][1], mean = data.reduce((a, d) => a + d[1], 0) / data.length;
  $("error-info").textContent = `now ${fmt(last, 1)} um · mean ${fmt(mean, 1)} um · max ${fmt(emax, 1)} um over ${fmt(t1 - t0, 0)} s`;
}

function logLine(text, ok) {
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  if (!ok) li.className = "bad";
  $("log").prepend(li);
}

function showToml(settings) {
  $("detector-toml").textContent = "[vision]\n" + Object.entries(settings).map(([k, v]) => `${k} = ${v}`).join("\n");
}

// ---- controls ----------------------------------------------------------------------------

$("stop").onclick = () => send({ op: "stop" });
$("release").onclick = () => send({ op: "release" });
$("path-start").onclick = () => send({ op: "path", shape: $("shape").value, size_um: +$("size").value, speed_um_s: +$("speed").value });
$("path-stop").onclick = () => send({ op: "path_stop" });
$("record").onclick = () => send({ op: "record", on: !(live.state && live.state.recording.on) });
function detectorSettings() {
  const settings = {};
  for (const name of Object.keys(live.hello.detector)) settings[name] = +$(name).value;
  showToml(settings);
  return settings;
}
$("detector-preview").onclick = () => send({ op: "detector", ...detectorSettings() });
$("detector-apply").onclick = () => {
  const settings = detectorSettings();
  send({ op: "detector", ...settings });  // the preview follows what the vision node is asked to apply
  send({ op: "detector_apply", ...settings });
};
for (const button of $("workflow").querySelectorAll("button")) {
  button.onclick = () => {
    const step = button.dataset.step, request = { op: "workflow", step };
    if (step === "drive_to_start") {
      if (!live.start) { logLine("pick a start point on the image first (mode: pick a start point)", false); return; }
      Object.assign(request, { x_px: live.start[0], y_px: live.start[1], speed_um_s: +$("speed").value });
    }
    if (step === "track" || step === "iterate") Object.assign(request, { shape: $("shape").value, size_um: +$("size").value,
      speed_um_s: +$("speed").value, laps: +$("laps").value, mode: $("controller").value, online: $("online").checked });
    send(request);
  };
}
$("track-drawn").onclick = () => send({ op: "path", points_px: live.drawn, speed_um_s: +$("speed").value });
// The chosen or drawn path is checked against the model (`cellbot track`'s check) whenever it changes.
function checkFeasibility(drawn) {
  if (!live.state || !live.state.model) return;
  live.checkingDrawn = drawn && live.drawn.length >= 2;
  send(live.checkingDrawn ? { op: "feasibility", points_px: live.drawn, speed_um_s: +$("speed").value }
    : { op: "feasibility", shape: $("shape").value, size_um: +$("size").value, speed_um_s: +$("speed").value });
}
for (const id of ["shape", "size"]) $(id).addEventListener("change", () => checkFeasibility(false));
$("speed").addEventListener("change", () => checkFeasibility(live.checkingDrawn));
$("keepout-clear").onclick = () => send({ op: "keep_out_remove", all: true });
$("clear-drawn").onclick = () => { live.drawn = []; $("track-drawn").disabled = true; drawImages(); checkFeasibility(false); };

function mode() { return document.querySelector("input[name=mode]:checked").value; }
function eventPx(event) {
  const canvas = $("image"), box = canvas.getBoundingClientRect();
  return fromCanvas((event.clientX - box.left) * canvas.width / box.width, (event.clientY - box.top) * canvas.height / box.height);
}
$("image").addEventListener("mousedown", (event) => {
  if (!live.state || !live.state.image.width_px) return;
  const [x, y] = eventPx(event);
  if (mode() === "draw") { live.drawing = true; live.drawn = [[x, y]]; return; }
  if (mode() === "start") { live.start = [x, y]; drawImages(); return; }
  if (mode() === "keepout") { live.zone = { x, y, r: 0 }; return; }
  if (mode() === "goto") { send({ op: "goto", x_px: x, y_px: y, speed_um_s: +$("goto-speed").value }); return; }
  const cands = live.state.candidates || [];
  let best = null, bestD = Infinity;
  for (const c of cands) { const d = Math.hypot(c.x_px - x, c.y_px - y); if (d < bestD) { best = c; bestD = d; } }
  live.picked = best ? [best.x_px, best.y_px] : [x, y];
  send({ op: "select", x_px: live.picked[0], y_px: live.picked[1] });
});
$("image").addEventListener("mousemove", (event) => {
  if (live.zone) { const [x, y] = eventPx(event); live.zone.r = Math.hypot(x - live.zone.x, y - live.zone.y); drawImages(); return; }
  if (!live.drawing) return;
  const [x, y] = eventPx(event), last = live.drawn[live.drawn.length - 1];
  if (Math.hypot(x - last[0], y - last[1]) > 3) { live.drawn.push([x, y]); drawImages(); }
});
window.addEventListener("mouseup", () => {
  if (live.zone) {  // a drag sets the radius in sensor px, a click alone takes the radius input (um)
    const z = live.zone;
    live.zone = null;
    send(z.r >= 2 ? { op: "keep_out_add", x_px: z.x, y_px: z.y, radius_px: z.r }
      : { op: "keep_out_add", x_px: z.x, y_px: z.y, radius_um: +$("keepout-radius").value });
    return;
  }
  if (!live.drawing) return;
  live.drawing = false;
  $("track-drawn").disabled = live.drawn.length < 2;
  checkFeasibility(true);
});
document.addEventListener("keydown", (event) => { if (event.key === "Escape") send({ op: "stop" }); });

connect();
