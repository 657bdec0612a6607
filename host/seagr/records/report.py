"""The interaction log as a summary table (STOPs and e-stops with how long they stopped the robot), a per-visit table with clock times, visits and distinct badges per hour, and a PNG timeline (detail for a short log or a time window, else an hourly overview)."""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Iterable

from .. import _protocol as P
from .summary import SummaryFold, VisitRow, clock_of, seconds_of

GATE_ORDER = [g.name.lower() for g in P.GateState]
EMOTION_ORDER = ["stressed", "unknown", "neutral", "relaxed"]
DETAIL_MAX_S = 2 * 3600  # a log (or window) up to this long is drawn in detail; longer ones as an hourly overview
STOP_COLOR = "#ff9900"  # the host's STOP, in the timeline (amber)
ESTOP_COLOR = "#cc0000"  # the e-stop (red)
STOP_LABELS = {"stop": "STOP (host latch)", "estop": "e-stop (D7 loop)"}
_HHMM = re.compile(r"^([01][0-9]|2[0-3]):[0-5][0-9]$")
_WALL_CLOCK = re.compile(rb'"wall": ?"\d{4}-\d\d-\d\dT(\d\d:\d\d)')


def parse_hhmm(text: str, name: str) -> str:
    """A clock time HH:MM as given to --from/--to; ValueError naming the option otherwise."""
    t = text.strip()
    if len(t) == 4 and t[1] == ":":
        t = "0" + t
    if t == "24:00":
        return t
    if not _HHMM.match(t):
        raise ValueError(f"{name} {text!r}: expected a clock time HH:MM (00:00 to 24:00)")
    return t


def fold(records: Iterable[dict[str, Any]]) -> SummaryFold:
    """Every record folded into one summary."""
    f = SummaryFold()
    for r in records:
        f.add(r)
    return f


def summarize(records: Iterable[dict[str, Any]] | SummaryFold) -> dict[str, Any]:
    """Counts and timings of a log (the same fold the live run keeps)."""
    f = records if isinstance(records, SummaryFold) else fold(records)
    return f.summary()


def table(summary: dict[str, Any]) -> str:
    """The summary as an aligned two-column table, then visits (and distinct badges) per hour."""
    labels = [
        ("first", "first record"), ("last", "last record"),
        ("span_s", "log span (s)"), ("visits", "visits (zone entered)"), ("greets_sent", "GREET sent"),
        ("greets_failed", "GREET refused or lost"), ("fallbacks", "fallback greetings"),
        ("gestures_started", "gestures started"), ("gestures_aborted", "gestures aborted"),
        ("too_close", "too close (step back)"), ("sensor_faults", "sonar faults"), ("host_lost", "host lost (firmware)"),
        ("link_down", "link down (host)"), ("badges_read", "badges read"), ("badges_registered", "badges registered"),
        ("face_analysis", "visitors with face analysis"), ("spoken", "phrases spoken"), ("speech_failed", "speech failures"),
        ("notices", "notices (log, subscribers)"),
        ("second_turns", "second turns (badge-less visitors)"), ("second_greets", "follow-up GREETs taken"),
        ("replies", "replies heard"),
        ("stops", "STOPs (host latch)"), ("stop_s", "stopped by STOP (s)"),
        ("estops", "e-stops (D7 loop opened)"), ("estop_s", "stopped by the e-stop (s)"),
        ("estop_wiring", "e-stop wiring faults"), ("distinct_badges", "distinct badges (visitors)"),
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
    per_hour = summary.get("visits_per_hour") or {}
    badges = summary.get("badges_per_hour") or {}
    if per_hour:
        rows.append("")
        rows.append("visits per hour (a visitor may come back: distinct badges shown where badges were read)")
        top = max(per_hour.values()) or 1
        for hour, n in per_hour.items():
            rows.append(f"  {hour}:00  {n:5d} visit(s) {badges.get(hour, 0):5d} badge(s)  {'#' * round(40 * n / top)}")
    return "\n".join(rows)


def visit_rows(records: Iterable[dict[str, Any]] | SummaryFold) -> list[VisitRow]:
    """One row per decided visitor."""
    f = records if isinstance(records, SummaryFold) else fold(records)
    return list(f.visit_rows)


def in_window(clock: str | None, window: tuple[str, str] | None) -> bool:
    """Whether a clock time HH:MM:SS lies in [from, to) (True without a window)."""
    if window is None:
        return True
    return clock is not None and window[0] <= clock[:5] < window[1]


def visits_table(records: Iterable[dict[str, Any]] | SummaryFold, window: tuple[str, str] | None = None) -> str:
    """One line per decision: clock time (or seconds since start), badge hash, culture, gesture, emotion, alpha/beta, tone, GREET latency."""
    rows = [("time", "badge", "culture", "gesture", "emotion", "alpha/beta", "tone", "GREET (ms)", "second turn")]
    for v in visit_rows(records):
        if not in_window(v.clock, window):
            continue
        latency = f"{v.greet_ms:.0f}" if v.outcome == "greeted" and v.greet_ms is not None else "not sent"
        rows.append((v.clock or f"{v.t_ms / 1000:.1f} s", v.badge or "-", v.culture, v.gesture, v.emotion,
                     f"{v.alpha:.2f}/{v.beta:.2f}", v.tone, latency, v.second_turn or "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def window_records(path: str | Path, window: tuple[str, str]) -> list[dict[str, Any]]:
    """The records of a log whose wall clock lies in the window (lines outside it are not parsed)."""
    out = []
    with open(path, "rb") as f:
        for raw in f:
            m = _WALL_CLOCK.search(raw, 0, 200)
            if m is None or not window[0] <= m.group(1).decode() < window[1]:
                continue
            try:
                rec = json.loads(raw)
            except (ValueError, RecursionError):
                continue
            if isinstance(rec, dict) and isinstance(rec.get("t_ms"), (int, float)) and isinstance(rec.get("kind"), str):
                out.append(rec)
    return out


def timeline_png(records: Iterable[dict[str, Any]] | SummaryFold, out: str | Path,
                 title: str = "SEAGR interaction timeline", detail: list[dict[str, Any]] | None = None) -> Path:
    """Draw the timeline into a PNG: detail (distance, gate, gestures, emotion) for a short log or a window, else an hourly overview."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(records, SummaryFold):
        f = records
    else:
        records = list(records)
        f = fold(records)
        span = f.summary()["span_s"]
        if detail is None and span <= DETAIL_MAX_S:
            detail = records
    if detail:
        return _detail_png(detail, out, title)
    return _overview_png(f, out, title)


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _overview_png(f: SummaryFold, out: Path, title: str) -> Path:
    """An hourly overview: visits, greetings, fallbacks, STOPs and e-stops per hour; the emotions of each hour."""
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator
    hours = sorted(f.hours)
    fig, (ax_v, ax_e) = plt.subplots(2, 1, sharex=True, figsize=(11, 6), height_ratios=[3, 2])
    x = list(range(len(hours)))
    bins = [f.hours[h] for h in hours]
    w = 0.17
    ax_v.bar([i - 2 * w for i in x], [b.visits for b in bins], width=w, label="visits", color="tab:blue")
    ax_v.bar([i - w for i in x], [b.greeted for b in bins], width=w, label="greeted (GREET)", color="tab:green")
    ax_v.bar(x, [b.fallbacks for b in bins], width=w, label="fallback", color="tab:olive")
    ax_v.bar([i + w for i in x], [b.stops for b in bins], width=w, label="STOPs", color=STOP_COLOR)
    ax_v.bar([i + 2 * w for i in x], [b.estops for b in bins], width=w, label="e-stops", color=ESTOP_COLOR)
    ax_v.set_ylabel("per hour")
    ax_v.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=5, fontsize=8, frameon=False)
    bottom = [0] * len(hours)
    colors = {"relaxed": "tab:green", "neutral": "tab:gray", "stressed": "tab:red", "unknown": "black"}
    for emo in reversed(EMOTION_ORDER):
        vals = [b.emotions.get(emo, 0) for b in bins]
        ax_e.bar(x, vals, bottom=bottom, color=colors[emo], label=emo, width=0.6)
        bottom = [a + b for a, b in zip(bottom, vals)]
    ax_e.set_ylabel("emotions")
    ax_e.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize=8, ncol=4, frameon=False)
    labels = [h[-2:] + ":00" if i and hours[i - 1][:10] == h[:10] else h[5:10] + "\n" + h[-2:] + ":00"
              for i, h in enumerate(hours)]
    ax_e.set_xticks(x, labels, fontsize=8)
    ax_e.set_xlabel("hour of the day (use --from HH:MM --to HH:MM for detail)")
    for ax in (ax_v, ax_e):
        ax.grid(True, axis="y", alpha=0.3)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: whole numbers only
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _detail_png(records: list[dict[str, Any]], out: Path, title: str) -> Path:
    """Distance, gate state, gestures and emotion against time (seconds since start, or clock time when known)."""
    plt = _pyplot()
    from datetime import datetime

    import matplotlib.dates as mdates

    def when(r: dict[str, Any]) -> Any:
        """The x of a record: its wall clock, else seconds."""
        w = r.get("wall")
        if clock_mode:
            return mdates.date2num(datetime.fromisoformat(w).replace(tzinfo=None))  # the clock as written
        return r["t_ms"] / 1000.0

    clock_mode = all(isinstance(r.get("wall"), str) and clock_of(r) for r in records)
    if clock_mode:
        try:
            for r in records:
                datetime.fromisoformat(r["wall"])
        except ValueError:
            clock_mode = False
    t = when
    dist = [(t(r), r["distance_mm"]) for r in records if r["kind"] in ("status", "event")
            and isinstance(r.get("distance_mm"), (int, float))]
    gate = [(t(r), r["gate"]) for r in records if r["kind"] in ("status", "event") and r.get("gate") in GATE_ORDER]
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(11, 9), height_ratios=[3, 2, 1.4, 1.4, 0.9])
    ax_d, ax_g, ax_m, ax_e, ax_s = axes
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
    start: tuple[Any, str] | None = None
    labelled = 0
    for r in records:
        if r["kind"] != "event":
            continue
        if r.get("event") == "gesture_started":
            start = (t(r), str(r.get("detail")))
        elif r.get("event") in ("gesture_done", "gesture_aborted") and start is not None:
            t0, name = start
            start = None
            color = "tab:red" if r["event"] == "gesture_aborted" else "tab:orange"
            ax_m.barh(0, t(r) - t0, left=t0, height=0.6, color=color)
            if labelled < 60:  # beyond that labels only cover each other
                ax_m.text(t0, 0.45, name, fontsize=7, va="bottom", clip_on=True)
                labelled += 1
        elif r.get("event") == "fallback_used":
            ax_m.plot([t(r)], [0], "kx")
    for r in records:
        if r["kind"] == "greet" and r.get("sent") is True:
            ax_m.axvline(t(r), color="tab:green", lw=0.8, ls="--")
        if r["kind"] == "speech" and r.get("spoken") is True:
            ax_m.plot([t(r)], [-0.45], "v", color="tab:cyan", ms=5)
    ax_m.set_yticks([])
    ax_m.set_ylim(-0.7, 1.1)
    ax_m.set_ylabel("gesture")
    colors = {"relaxed": "tab:green", "neutral": "tab:gray", "stressed": "tab:red", "unknown": "black"}
    for r in records:
        if r["kind"] == "decision" and r.get("emotion") in EMOTION_ORDER:
            ax_e.plot([t(r)], [EMOTION_ORDER.index(r["emotion"])], "o", color=colors[r["emotion"]])
    ax_e.set_yticks(range(len(EMOTION_ORDER)), EMOTION_ORDER, fontsize=7)
    ax_e.set_ylim(-0.5, len(EMOTION_ORDER) - 0.5)
    ax_e.set_ylabel("emotion")
    _stop_row(ax_s, records, t)
    if clock_mode:
        ax_s.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M:%S"))
        ax_s.set_xlabel("clock time")
    else:
        ax_s.set_xlabel("time since start (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _stop_row(ax: Any, records: list[dict[str, Any]], t: Any) -> None:
    """The timeline's last row: when the robot was stopped, a STOP (amber) and an e-stop (red) told apart, each from
    its stopped event to the resume that cleared it (to the end of the records when none did)."""
    f = fold(records)
    spans = list(f.stop_spans)
    if spans:
        x_of = {seconds_of(r): t(r) for r in records}
        end_x = t(records[-1])
        for span in spans:
            x0 = x_of.get(span.start_s)
            x1 = end_x if span.end_s is None else x_of.get(span.end_s, end_x)
            if x0 is not None:
                color = STOP_COLOR if span.kind == "stop" else ESTOP_COLOR
                ax.barh(0, x1 - x0, left=x0, height=0.8, color=color, label=STOP_LABELS[span.kind])
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles))
        ax.legend(unique.values(), unique.keys(), loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, fontsize=8,
                  frameon=False)
    ax.set_yticks([])
    ax.set_ylim(-0.6, 0.6)
    ax.set_ylabel("stopped")
