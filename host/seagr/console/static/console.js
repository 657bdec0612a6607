// console.js: what every console page shares: POST with the CSRF token, STOP and RESUME, writing a line.
"use strict";
const CSRF = document.querySelector('meta[name="csrf-token"]').content;

// POST a JSON body to the console; resolves to the answer's JSON (with status) whatever the status.
async function post(path, body) {
  const r = await fetch(path, {method: "POST", credentials: "same-origin",
    headers: {"Content-Type": "application/json", "X-CSRF-Token": CSRF}, body: JSON.stringify(body || {})});
  let data;
  try { data = await r.json(); } catch (e) { data = {ok: false, error: await r.text()}; }
  data.status = r.status;
  return data;
}

// Show one line of feedback under the header.
function say(text, bad) {
  const el = document.getElementById("answer");
  el.textContent = text;
  el.style.color = bad ? "#c62828" : "#2e7d32";
}

// STOP and RESUME go through the session's operator, as the keys and seagr-host stop do.
for (const command of ["stop", "resume"]) {
  document.getElementById(command).addEventListener("click", async () => {
    const a = await post("/api/operator/" + command);
    say(a.answer || a.error, !a.ok);
  });
}
