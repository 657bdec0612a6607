"""The interaction log as a summary table and a PNG timeline (distance, gate state, gestures, emotion)."""
from __future__ import annotations

import statistics
from collections import Counter
from pathlib import Path
from typing import Any

from . import _protocol as P

GATE_ORDER = [g.name.lower() for g in P.GateState]
EMOTION_ORDER = ["stressed", "unknown", "neutral", "relaxed"]


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts and timings of a log."""
    events = Counter(r.get("event") for r in records if r["kind"] == "event")
    greets = [r for r in records if r["kind"] == "greet"]
    sent = [r for r in greets if r.get("sent")]
    greet_ms = [r["greet_ms"] for r in sent if isinstance(r.get("greet_ms"), (int, float))]
    rtt_ms = [r["rtt_ms"] for r in sent if isinstance(r.get("rtt_ms"), (int, float))]
    decisions = [r for r in records if r["kind"] == "decision"]
    badges = [r for r in records if r["kind"] == "badge"]
    speech = [r for r in records if r["kind"] == "speech"]
    links = Counter(r.get("state") for r in records if r["kind"] == "link")
    span_s = (records[-1]["t_ms"] - records[0]["t_ms"]) / 1000.0 if records else 0.0
    return {
        "span_s": round(span_s, 1),
        "visits": events.get("zone_entered", 0),
        "greets_sent": len(sent),
        "greets_failed": len(greets) - len(sent),
        "fallbacks": events.get("fallback_used", 0),
        "gestures_started": events.get("gesture_started", 0),
        "gestures_aborted": events.get("gesture_aborted", 0),
        "too_close": events.get("too_close", 0),
        "sensor_faults": events.get("sensor_fault", 0),
        "host_lost": events.get("host_lost", 0),
        "link_down": links.get("down", 0),
        "badges_read": sum(1 for b in badges if b.get("badge")),
        "badges_registered": sum(1 for b in badges if b.get("registered")),
        "face_analysis": sum(1 for d in records if d["kind"] == "consent" and d.get("consent")),
        "cultures": dict(Counter(d.get("culture") for d in decisions)),
        "gestures": dict(Counter(d.get("gesture") for d in decisions)),
        "emotions": dict(Counter(d.get("emotion") for d in decisions)),
        "tones": dict(Counter(d.get("tone") for d in decisions)),
        "spoken": sum(1 for s in speech if s.get("spoken")),
        "speech_failed": sum(1 for s in speech if not s.get("spoken") and s.get("reason") != "voice off"),
        "greet_ms_median": round(statistics.median(greet_ms), 1) if greet_ms else None,
        "greet_ms_worst": round(max(greet_ms), 1) if greet_ms else None,
        "rtt_ms_median": round(statistics.median(rtt_ms), 2) if rtt_ms else None,
    }


def table(summary: dict[str, Any]) -> str:
    """The summary as an aligned two-column table."""
    labels = [
        ("span_s", "log span (s)"), ("visits", "visits (zone entered)"), ("greets_sent", "GREET sent"),
        ("greets_failed", "GREET refused or lost"), ("fallbacks", "fallback greetings"),
        ("gestures_started", "gestures started"), ("gestures_aborted", "gestures aborted"),
        ("too_close", "too close (step back)"), ("sensor_faults", "sonar faults"), ("host_lost", "host lost (firmware)"),
        ("link_down", "link down (host)"), ("badges_read", "badges read"), ("badges_registered", "badges registered"),
        ("face_analysis", "visitors with face analysis"), ("spoken", "phrases spoken"), ("speech_failed", "speech failures"),
        ("greet_ms_median", "zone entered -> GREET, median (ms)"), ("greet_ms_worst", "zone entered -> GREET, worst (ms)"),
        ("rtt_ms_median", "GREET -> ACK, median (ms)"),
        ("cultures", "cultures"), ("gestures", "gestures"), ("emotions", "emotions"), ("tones", "tones"),
    ]
    width = max(len(label) for _, label in labels)
    rows = []
    for key, label in labels:
        value = summary.get(key)
        if isinstance(value, dict):
            value = ", ".join(f"{k} {v}" for k, v in sorted(value.items(), key=lambda kv: -kv[1])) or "-"
        rows.append(f"{label:<{width}}  {'-' if value is None else value}")
    return "\n".join(rows)


def visits_table(records: list[dict[str, Any]]) -> str:
    """One line per decision: when, badge hash, culture, gesture, emotion, alpha/beta, tone, GREET latency."""
    rows = [("t (s)", "badge", "culture", "gesture", "emotion", "alpha/beta", "tone", "GREET (ms)")]
    pairs: list[tuple[dict[str, Any], dict[str, Any]]] = []
    for r in records:  # each decision with the greet record that follows it
        if r["kind"] == "decision":
            pairs.append((r, {}))
        elif r["kind"] == "greet" and pairs and not pairs[-1][1]:
            pairs[-1] = (pairs[-1][0], r)
    for d, g in pairs:
        latency = f"{g['greet_ms']:.0f}" if g.get("sent") and isinstance(g.get("greet_ms"), (int, float)) else "not sent"
        rows.append((f"{d['t_ms'] / 1000:.1f}", d.get("badge") or "-", str(d.get("culture")), str(d.get("gesture")),
                     str(d.get("emotion")), f"{d.get('alpha', 0):.2f}/{d.get('beta', 0):.2f}", str(d.get("tone")), latency))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def timeline_png(records: list[dict[str, Any]], out: str | Path, title: str = "SEAGR interaction timeline") -> Path:
    """Draw distance, gate state, gestures and emotion against time into a PNG; its path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t = lambda r: r["t_ms"] / 1000.0  # noqa: E731 - seconds since the log opened
    dist = [(t(r), r["distance_mm"]) for r in records if r["kind"] in ("status", "event") and "distance_mm" in r]
    dist.sort()
    gate = sorted((t(r), r["gate"]) for r in records if r["kind"] in ("status", "event") and r.get("gate") in GATE_ORDER)
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(11, 8), height_ratios=[3, 2, 1.4, 1.4])
    ax_d, ax_g, ax_m, ax_e = axes
    if dist:
        ax_d.plot([a for a, _ in dist], [b if b else float("nan") for _, b in dist], ".-", ms=3, lw=1,
                  color="tab:blue", label="filtered distance (gap: no echo)")
    ax_d.axhspan(P.CONFIG_SPECS[P.ConfigKey.D_MIN_MM].default, P.CONFIG_SPECS[P.ConfigKey.D_MAX_MM].default, color="tab:green", alpha=0.08, label="social zone (default)")
    ax_d.set_ylabel("distance (mm)")
    ax_d.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, fontsize=8, frameon=False)
    ax_d.set_ylim(bottom=0)
    if gate:
        ax_g.step([a for a, _ in gate], [GATE_ORDER.index(g) for _, g in gate], where="post", color="tab:purple")
    ax_g.set_yticks(range(len(GATE_ORDER)), GATE_ORDER, fontsize=7)
    ax_g.set_ylabel("gate")
    starts: dict[int, tuple[float, str]] = {}
    row = 0
    for r in records:
        if r["kind"] != "event":
            continue
        if r.get("event") == "gesture_started":
            starts[row] = (t(r), str(r.get("detail")))
        elif r.get("event") in ("gesture_done", "gesture_aborted") and row in starts:
            t0, name = starts.pop(row)
            color = "tab:red" if r["event"] == "gesture_aborted" else "tab:orange"
            ax_m.barh(0, t(r) - t0, left=t0, height=0.6, color=color)
            ax_m.text(t0, 0.45, name, fontsize=8, va="bottom")
        elif r.get("event") == "fallback_used":
            ax_m.plot([t(r)], [0], "kx")
    for r in records:
        if r["kind"] == "greet" and r.get("sent"):
            ax_m.axvline(t(r), color="tab:green", lw=0.8, ls="--")
        if r["kind"] == "speech" and r.get("spoken"):
            ax_m.plot([t(r)], [-0.45], "v", color="tab:cyan", ms=5)
    ax_m.set_yticks([])
    ax_m.set_ylim(-0.7, 1.1)
    ax_m.set_ylabel("gesture")
    emo = [(t(r), r.get("emotion")) for r in records if r["kind"] == "decision" and r.get("emotion") in EMOTION_ORDER]
    colors = {"relaxed": "tab:green", "neutral": "tab:gray", "stressed": "tab:red", "unknown": "black"}
    for x, e in emo:
        ax_e.plot([x], [EMOTION_ORDER.index(e)], "o", color=colors[e])
    ax_e.set_yticks(range(len(EMOTION_ORDER)), EMOTION_ORDER, fontsize=7)
    ax_e.set_ylim(-0.5, len(EMOTION_ORDER) - 0.5)
    ax_e.set_ylabel("emotion")
    ax_e.set_xlabel("time since start (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
