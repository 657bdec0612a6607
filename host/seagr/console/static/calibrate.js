// calibrate.js: the calibration page: jog the chosen joint, store its neutral/min/max, set d_min/d_max, save.
"use strict";
let joints = [];

// The joint chosen in the list.
const chosen = () => document.getElementById("joint").value;

// Show a joint's limits and where it is.
function showJoint(j) {
  document.getElementById("joint-info").textContent =
    `D${j.pin}: at ${j.at_us} µs, neutral ${j.neutral_us} µs, limits ${j.min_us}..${j.max_us} µs`;
  document.getElementById("target").min = j.min_us;
  document.getElementById("target").max = j.max_us;
  document.body.dataset.at = j.at_us;
}

// Read every joint and the gate from the board.
async function load() {
  const r = await (await fetch("/api/calibration", {credentials: "same-origin"})).json();
  if (!r.ok) { say(r.error, true); return; }
  joints = r.result.joints;
  const sel = document.getElementById("joint"), keep = sel.value;
  sel.replaceChildren(...joints.map(j => { const o = document.createElement("option"); o.value = o.textContent = j.servo; return o; }));
  if (keep) sel.value = keep;
  showJoint(joints.find(j => j.servo === chosen()));
  const g = r.result.gate;
  document.getElementById("d_min_mm").value = g.d_min_mm;
  document.getElementById("d_max_mm").value = g.d_max_mm;
  document.getElementById("gate-info").textContent =
    `hysteresis ${g.hysteresis_mm} mm; d_min may be ${g.ranges.d_min_mm.join("..")}, d_max ${g.ranges.d_max_mm.join("..")} mm now`;
  document.body.dataset.loaded = "1";
}

// One calibration request; the page reloads what the board holds afterwards.
async function act(action, body, text) {
  document.body.dataset.busy = "1";
  const a = await post("/api/calibration/" + action, body);
  say(a.ok ? text(a.result) : a.error, !a.ok);
  await load();
  document.body.dataset.busy = "";
}

document.getElementById("joint").addEventListener("change", () => showJoint(joints.find(j => j.servo === chosen())));
for (const b of document.querySelectorAll("[data-step]")) {
  b.addEventListener("click", () => act("jog", {servo: chosen(), step_us: Number(b.dataset.step)}, r => `${r.servo} at ${r.at_us} µs`));
}
document.getElementById("goto").addEventListener("click", () =>
  act("jog", {servo: chosen(), us: Number(document.getElementById("target").value)}, r => `${r.servo} at ${r.at_us} µs`));
for (const b of document.querySelectorAll("[data-store]")) {
  b.addEventListener("click", () => act("store", {servo: chosen(), what: b.dataset.store},
    r => `${r.servo}: ${r.stored} = ${r.us} µs stored (not saved yet)`));
}
document.getElementById("done").addEventListener("click", () => act("done", {servo: chosen()}, r => `${r.servo} back at ${r.at_us} µs`));
document.getElementById("apply-gate").addEventListener("click", () => act("gate", {
  d_min_mm: Number(document.getElementById("d_min_mm").value), d_max_mm: Number(document.getElementById("d_max_mm").value)},
  g => `gate ${g.d_min_mm}..${g.d_max_mm} mm (not saved yet)`));
document.getElementById("save").addEventListener("click", () => act("save", {}, t => t));
load();
