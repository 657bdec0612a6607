// venue.js: the venue page: polls /api/venue every 2 s and draws one row per robot (text only, never HTML).
"use strict";

// One table cell with text.
function cell(row, text) {
  const td = document.createElement("td");
  td.textContent = text;
  row.appendChild(td);
}

// Draw the venue view.
function draw(v) {
  document.getElementById("title").textContent = "Venue " + v.venue + " on " + v.broker;
  document.getElementById("venue-error").textContent = v.error || "";
  const body = document.querySelector("#robots tbody");
  body.replaceChildren();
  for (const r of v.robots) {
    const row = document.createElement("tr");
    cell(row, r.robot);
    cell(row, r.online ? r.state : "offline");
    cell(row, r.greetings_hour);
    cell(row, r.greetings);
    cell(row, r.fallbacks);
    cell(row, r.queued);
    cell(row, r.last_seen ? r.last_seen.slice(11, 19) + " (" + (r.seen_ago || "?") + " ago)" : "-");
    cell(row, Object.entries(r.faults || {}).map(([k, n]) => k + " " + n).join(", ") || "-");
    row.className = r.online ? "" : "bad";
    body.appendChild(row);
  }
}

// Fetch the view, then again in 2 s.
async function poll() {
  try {
    const r = await fetch("/api/venue", {credentials: "same-origin"});
    if (r.ok) draw(await r.json());
  } catch (e) {
    document.getElementById("venue-error").textContent = "console unreachable: " + e;
  }
  setTimeout(poll, 2000);
}

poll();
