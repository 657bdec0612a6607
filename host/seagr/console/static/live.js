// live.js: the live page: the state from the event stream (SSE) drawn as tiles, a sonar plot and tables; the preview.
"use strict";

// Set a tile's text and how good the news is: "bad", "warn", "good" (or true for bad, false for good).
function tile(id, text, level) {
  const el = document.getElementById(id);
  el.textContent = text;
  el.className = typeof level === "string" ? level : level ? "bad" : "good";
}

// The sonar's last 30 s with the zone's edges.
function plot(s) {
  const c = document.getElementById("sonar"), g = c.getContext("2d"), W = c.width, H = c.height, top = 4000;
  g.clearRect(0, 0, W, H);
  const x = t => W * (1 + t / 30), y = mm => H - H * Math.min(mm, top) / top;
  g.strokeStyle = "#ddd"; g.fillStyle = "#888"; g.font = "11px sans-serif";
  for (let mm = 0; mm <= top; mm += 1000) {
    g.beginPath(); g.moveTo(0, y(mm)); g.lineTo(W, y(mm)); g.stroke(); g.fillText(mm / 1000 + " m", 2, y(mm) - 2);
  }
  for (const [mm, colour, name] of [[s.d_min_mm, "#c62828", "d_min"], [s.d_max_mm, "#2e7d32", "d_max"]]) {
    if (mm == null) continue;
    g.strokeStyle = colour; g.setLineDash([6, 4]); g.beginPath(); g.moveTo(0, y(mm)); g.lineTo(W, y(mm)); g.stroke();
    g.setLineDash([]); g.fillStyle = colour; g.fillText(name + " " + mm + " mm", W - 110, y(mm) - 3);
  }
  g.strokeStyle = "#1565c0"; g.lineWidth = 2; g.beginPath();
  let pen = false;  // 0 mm is no reading (before the first ping): a gap in the line
  for (const [t, mm] of s.sonar) {
    if (mm <= 0) { pen = false; continue; }
    if (pen) g.lineTo(x(t), y(mm)); else g.moveTo(x(t), y(mm));
    pen = true;
  }
  g.stroke(); g.lineWidth = 1;
}

// Fill a table body with rows of cells.
function rows(id, data) {
  const body = document.querySelector("#" + id + " tbody");
  body.replaceChildren(...data.map(cells => {
    const tr = document.createElement("tr");
    for (const v of cells) { const td = document.createElement("td"); td.textContent = v; tr.appendChild(td); }
    return tr;
  }));
}

const num = (v, d) => (v == null ? "–" : Number(v).toFixed(d));

// Draw one state snapshot.
function show(s) {
  const last = s.sonar.length ? s.sonar[s.sonar.length - 1][1] : null;
  tile("link", s.link.state + (s.link.fw_version ? " (fw " + s.link.fw_version + ")" : ""), s.link.state !== "up");
  tile("gate", s.gate, ["stopped", "too_close", "fault"].includes(s.gate));
  tile("sensor", s.sensor, s.sensor !== "ok");
  tile("estop", s.estop.text, s.estop.level);
  tile("latched", s.stop.text, s.stop.level);
  tile("host", s.host_online ? "online" : "lost", !s.host_online);
  tile("distance", last == null ? "–" : last + " mm", false);
  document.getElementById("zone").textContent =
    s.d_min_mm == null ? "" : "zone " + s.d_min_mm + "–" + s.d_max_mm + " mm";
  plot(s);
  rows("feed", s.feed.map(f => [f.time, f.turn === 2 ? "2nd" : "1st", f.culture, f.gesture, f.emotion,
    num(f.alpha, 2), num(f.beta, 2), f.tone, f.latency_ms == null ? "–" : Math.round(f.latency_ms) + " ms",
    f.fallback ? "yes" : "no", f.reply || "", f.outcome]));
  const c = s.counters, b = s.board;
  rows("counters", [["visits", c.visits], ["greeted (GREET sent)", c.greeted], ["board's fallback greetings", c.fallbacks],
    ["GREET not sent", c.refused], ["spoken", c.spoken], ["with face analysis (consent)", c.consented],
    ["step-backs", c.step_backs], ["sonar timeouts / stuck (board)", (b.sonar_timeouts ?? "–") + " / " + (b.sonar_stuck ?? "–")],
    ["link CRC errors (board)", b.rx_crc_errors ?? "–"]]);
  document.getElementById("day").textContent = s.day;
  document.getElementById("notices").replaceChildren(...s.notices.map(n => {
    const li = document.createElement("li"); li.textContent = n; return li; }));
  if (window.previewOn) document.getElementById("preview-note").textContent =
    "blurred but for consenting faces; " + s.preview_fps + " fps";
  document.body.dataset.version = s.version;
}

// Never stale green: with no message for STALE_MS (the server beats every 0.5 s) or a broken stream, every tile, the
// plot and the picture are greyed with the time of the last message; with the board's link down, its tiles are, with
// the time of its last data. The first message after that makes them live again.
const STALE_MS = 1500;
const opened = new Date();
let heard = 0, heardAt = null, broken = false, last = null;

const hhmmss = d => [d.getHours(), d.getMinutes(), d.getSeconds()].map(n => String(n).padStart(2, "0")).join(":");

function heardNow() { heard = performance.now(); heardAt = new Date(); broken = false; }

function staleness() {
  const silent = broken || performance.now() - (heardAt ? heard : 0) > STALE_MS;
  const boardDown = !silent && last !== null && last.link.state !== "up";
  const boardSince = last && last.board_wall_ms != null ? new Date(last.board_wall_ms) : null;
  for (const t of document.querySelectorAll(".tile")) {
    const own = t.querySelector("b").id === "link";
    const stale = silent || (boardDown && !own);
    const since = silent ? heardAt || opened : boardSince;
    t.classList.toggle("stale", stale);
    t.querySelector(".since").textContent = !stale ? "" : since ? "no data since " + hhmmss(since) : "no data since start";
  }
  for (const id of ["sonar", "preview"]) {
    const el = document.getElementById(id);
    if (el) el.classList.toggle("stale", silent || (boardDown && id === "sonar"));
  }
  const was = document.body.dataset.stale || "";
  const now = silent ? "stream" : boardDown ? "board" : "";
  if (now !== was) {
    document.body.dataset.stale = now;
    if (now === "stream") document.body.dataset.staleAt = Date.now();
  }
  document.getElementById("live").textContent = silent
    ? "no data since " + hhmmss(heardAt || opened) + ": the host does not answer (reconnecting…)"
    : heardAt ? "live: state " + (last ? last.version : "–") + " at " + hhmmss(heardAt) : "connecting…";
}
setInterval(staleness, 100);

fetch("/api/legend", {credentials: "same-origin"}).then(r => r.json()).then(l => {
  rows("legend", l.led);
  window.previewOn = l.preview !== "off";
  const img = document.getElementById("preview");
  if (window.previewOn) img.src = "/preview.mjpg";
  else { img.remove(); document.getElementById("preview-note").textContent = "preview off (the operator's choice)"; }
});

// The event stream; EventSource reconnects by itself, and when it gives up (a refused answer) a new one is made.
function listen() {
  const events = new EventSource("/api/events");
  events.addEventListener("state", e => { heardNow(); last = JSON.parse(e.data); show(last); staleness(); });
  events.addEventListener("beat", () => { heardNow(); staleness(); });
  events.onerror = () => {
    broken = true;
    staleness();
    if (events.readyState === EventSource.CLOSED) setTimeout(listen, 2000);
  };
}
listen();
