"""``report.html``: one page per run that a browser opens from the results folder, with no server.

:func:`write_report` reads only files in the run's folder (``metrics.json``, ``status_log.json``,
``coop_log.json``, the plots ``*.png``, the recordings ``*.rrd``, ``logs/``, ``missions/``) and
writes ``report.html`` beside them: a summary of the run, the headline figures of each evaluation
(search coverage, detection and tracking, cooperation, network, flight, energy), the plots embedded
(base64, so the page stands alone), a timeline of the UAVs' mission phases and modes, the
cooperative events and battery swaps, links to the recordings and logs (relative, so the folder
can move), and metrics.json in full. Pure HTML and CSS: no script, nothing fetched.

A file that is missing or unreadable leaves its section out (or says so); only an unreadable
``metrics.json`` gives a page that says nothing else.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Iterable

REPORT_NAME = "report.html"
# Plots in this order first, then any other *.png of the folder by name.
PLOT_ORDER = ("coverage.png", "timeline.png", "precision.png", "success.png")
PLOT_CAPTIONS = {
    "coverage.png": "Search coverage: what the cameras saw, where a target would have been detectable, "
                    "and each UAV's flown path.",
    "timeline.png": "Cooperation: each UAV's role over the run and when it had the target in view.",
    "precision.png": "Tracking precision: share of frames whose box centre is within a distance of the truth.",
    "success.png": "Tracking success: share of frames whose box overlaps the truth by more than a threshold.",
}
TIMELINE_ROWS_SHOWN = 400  # event rows in the table; the rest are counted
PHASE_COLORS = ("#8fb8de", "#f4b183", "#a9d18e", "#ffd966", "#c9a0dc", "#e06666", "#76a5af", "#d5a6bd",
                "#b7b7b7", "#3d85c6", "#93c47d", "#f6b26b")

CSS = """
:root { --fg: #1d1d1f; --muted: #5f6368; --line: #d9dce1; --bg: #ffffff; --band: #f5f6f8;
        --ok: #1e7d32; --bad: #b3261e; --warn: #9a6700; --accent: #0b57d0; }
* { box-sizing: border-box; }
body { margin: 0; font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       color: var(--fg); background: var(--bg); }
header { padding: 22px 32px 16px; border-bottom: 1px solid var(--line); background: var(--band); }
header h1 { margin: 0 0 4px; font-size: 24px; }
header .sub { color: var(--muted); }
nav { padding: 8px 32px; border-bottom: 1px solid var(--line); font-size: 14px; }
nav a { margin-right: 16px; color: var(--accent); text-decoration: none; }
main { padding: 8px 32px 40px; max-width: 1240px; }
section { margin-top: 26px; }
h2 { font-size: 19px; margin: 0 0 10px; padding-bottom: 4px; border-bottom: 2px solid var(--line); }
h3 { font-size: 16px; margin: 16px 0 6px; }
.badge { display: inline-block; padding: 2px 10px; border-radius: 12px; font-weight: 600; font-size: 14px;
         color: #fff; background: var(--muted); vertical-align: middle; }
.badge.ok { background: var(--ok); } .badge.bad { background: var(--bad); } .badge.warn { background: var(--warn); }
.cards { display: flex; flex-wrap: wrap; gap: 12px; }
.card { border: 1px solid var(--line); border-radius: 8px; padding: 10px 14px; min-width: 170px; background: #fff; }
.card .v { font-size: 22px; font-weight: 650; }
.card .k { color: var(--muted); font-size: 13px; }
table { border-collapse: collapse; margin: 6px 0 10px; font-size: 14px; }
th, td { border-bottom: 1px solid var(--line); padding: 4px 12px 4px 0; text-align: left; vertical-align: top; }
th { color: var(--muted); font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
td:first-child { white-space: nowrap; }
table.events { width: 100%; }
table.events th, table.events td { white-space: nowrap; }
table.events td:last-child { white-space: normal; }
.kv th { width: 220px; }
figure { margin: 14px 0 22px; }
figure img { max-width: 100%; border: 1px solid var(--line); border-radius: 6px; }
figcaption { color: var(--muted); font-size: 14px; margin-top: 4px; }
.scroll { max-height: 480px; overflow: auto; border: 1px solid var(--line); border-radius: 6px; padding: 0 10px; }
.muted { color: var(--muted); }
.err { color: var(--bad); }
code, pre { font: 13px/1.4 ui-monospace, "DejaVu Sans Mono", Menlo, monospace; }
pre { background: var(--band); padding: 10px; border-radius: 6px; overflow: auto; max-height: 560px; }
details summary { cursor: pointer; color: var(--accent); margin: 6px 0; }
svg text { font: 12px system-ui, "DejaVu Sans", sans-serif; }
"""


def write_report(out_dir: Path) -> Path:
    """Write ``out_dir/report.html`` from the files in ``out_dir``; returns its path."""
    out_dir = Path(out_dir)
    path = out_dir / REPORT_NAME
    path.write_text(render(out_dir), encoding="utf-8")
    return path


def render(out_dir: Path) -> str:
    """The report page for the run folder ``out_dir`` (see the module docstring)."""
    out_dir = Path(out_dir)
    met = _load_json(out_dir / "metrics.json")
    if not isinstance(met, dict):
        body = (f"<main><section><h2>No results</h2><p class='err'>metrics.json in {_e(out_dir)} is missing "
                f"or unreadable: {_e(met)}</p></section></main>")
        return _page("Run report", "", body)
    status = _load_json(out_dir / "status_log.json")
    coop = _load_json(out_dir / "coop_log.json")
    sections = [
        ("summary", "Summary", _summary(met)),
        ("results", "Results", _results(met)),
        ("plots", "Plots", _plots(out_dir)),
        ("timeline", "Timeline", _timeline(met, status if isinstance(status, list) else [],
                                           coop if isinstance(coop, list) else [])),
        ("files", "Recordings and files", _files(out_dir)),
        ("metrics", "metrics.json", "<details><summary>metrics.json in full</summary><pre>"
                                    + _e(json.dumps(met, indent=2)) + "</pre></details>"),
    ]
    sections = [(a, t, b) for a, t, b in sections if b]
    nav = "<nav>" + "".join(f"<a href='#{a}'>{_e(t)}</a>" for a, t, _ in sections) + "</nav>"
    body = nav + "<main>" + "".join(f"<section id='{a}'><h2>{_e(t)}</h2>{b}</section>" for a, t, b in sections) \
        + "</main>"
    title = f"{met.get('scenario', 'run')} (seed {met.get('seed', '?')})"
    reason = str(met.get("end_reason"))
    cls = "ok" if reason in ("completed", "time_limit") else "bad"
    sub = (f"<span class='badge {cls}'>{_e(reason)}</span> {_e(met.get('end_detail', ''))}"
           f"<br><span class='muted'>{_e(_fmt(met.get('sim_time_s'), 1))} s simulated in "
           f"{_e(_fmt(met.get('wall_time_s'), 1))} s (real-time factor {_e(_fmt(met.get('rtf'), 2))}) · "
           f"{_e(met.get('uavs', '?'))} UAVs · run {_e(met.get('run_id', ''))}</span>")
    return _page(f"Run report: {title}", sub, body)


# ----- sections -----
def _summary(met: dict) -> str:
    barrier = met.get("barrier") or {}
    codes = met.get("exit_codes") or {}
    bad_codes = {k: v for k, v in codes.items() if v not in (0, None)}
    rows = [
        ("Scenario", f"{met.get('scenario', '?')} ({met.get('scenario_path', '')})"),
        ("Seed", met.get("seed")),
        ("UAVs", met.get("uavs")),
        ("End", f"{met.get('end_reason')}: {met.get('end_detail', '')}"),
        ("Simulated time", f"{_fmt(met.get('sim_time_s'), 2)} s ({barrier.get('ticks', '?')} ticks of "
                           f"{barrier.get('sync_period_ms', '?')} ms)"),
        ("Wall time", f"{_fmt(met.get('wall_time_s'), 1)} s (real-time factor {_fmt(met.get('rtf'), 2)})"),
        ("Tick wall time", f"p50 {_fmt(barrier.get('tick_wall_ms_p50'), 2)} ms, "
                           f"p99 {_fmt(barrier.get('tick_wall_ms_p99'), 2)} ms"),
        ("Participants", ", ".join(map(str, barrier.get("participants") or [])) or "-"),
        ("Exit codes", ("all 0" if codes and not bad_codes else
                        ", ".join(f"{k}: {v}" for k, v in sorted(codes.items())) or "-")),
        ("Lost participants", "; ".join(f"{k}: {v}" for k, v in (met.get("lost") or {}).items()) or "none"),
        ("Malformed messages", sum((met.get("malformed_messages") or {}).values()) or "none"),
        ("State digest", met.get("state_digest", "-")),
        ("Versions", ", ".join(f"{k} {v}" for k, v in (met.get("versions") or {}).items()) or "-"),
    ]
    return _kv(rows, warn={"Exit codes"} if bad_codes else set())


def _results(met: dict) -> str:
    parts = []
    cov = met.get("coverage")
    if isinstance(cov, dict):
        parts.append(_coverage(cov))
    if met.get("detection") or met.get("tracking"):
        parts.append(_tracking(met.get("detection") or {}, met.get("tracking") or {}))
    coop = met.get("coop")
    if isinstance(coop, dict):
        parts.append(_coop(coop))
    net = met.get("network")
    if isinstance(net, dict):
        parts.append(_network(net))
    flight = met.get("flight")
    if isinstance(flight, dict) and (flight.get("per_uav") or flight.get("error")):
        parts.append(_flight(flight))
    if met.get("energy_drawn_wh") or met.get("battery_swaps"):
        parts.append(_energy(met))
    return "".join(parts)


def _coverage(cov: dict) -> str:
    if "error" in cov:
        return f"<h3>Search coverage</h3><p class='err'>{_e(cov['error'])}</p>"
    det = cov.get("detectable") or {}
    cards = [("Region seen", _pct(cov.get("fraction"))),
             ("Where a target was detectable", _pct(det.get("fraction")) if "fraction" in det else "not evaluated"),
             ("Mean POD (measured curve)", _fmt((det.get("pod") or {}).get("mean"), 3) if det.get("pod") else "not evaluated"),
             ("Region at POD ≥ 0.95", _pct((det.get("pod") or {}).get("fraction_ge_0_95")) if det.get("pod") else "not evaluated"),
             ("Sweeps completed", f"{cov.get('sweeps_completed', '?')} of {len(cov.get('per_uav') or {})}"),
             ("Longest sweep", _unit(cov.get("search_time_s_max"), "s", 1)),
             ("Region", _unit(cov.get("region_m2"), "m²", 0)),
             ("Camera frames", cov.get("camera_frames"))]
    rows = []
    for uid in sorted(cov.get("per_uav") or {}, key=_int):
        rows.append([f"UAV {uid}", _pct(cov["per_uav"][uid]), _pct((det.get("per_uav") or {}).get(uid)),
                     _unit((cov.get("search_time_s") or {}).get(uid), "s", 1),
                     _unit((cov.get("planned_length_m") or {}).get(uid), "m", 0),
                     _unit((cov.get("flown_length_m") or {}).get(uid), "m", 0)])
    note = (f"<p class='muted'>Planner {_e(cov.get('planner'))}, {_e(cov.get('cell_m'))} m cells; detectable: the "
            f"target's image box at least {_e(det.get('min_px'))} px and wholly in the image.</p>" if "min_px" in det else "")
    if det.get("pod"):
        note += ("<p class='muted'>POD: the scenario's measured probability of detection per pass "
                 "(search.pod_curve, benchmarks/bench_search_scan.py) at each cell's distance from the flown "
                 "passes, UAVs counted as independent looks.</p>")
    return ("<h3>Search coverage</h3>" + _cards(cards)
            + _table(["UAV", "sub-area seen", "detectable", "sweep time", "planned", "flown"], rows,
                     num={1, 2, 3, 4, 5}) + note)


def _tracking(detection: dict, tracking: dict) -> str:
    rows = []
    for uid in sorted(set(detection) | set(tracking), key=_int):
        d, t = detection.get(uid) or {}, tracking.get(uid) or {}
        rows.append([f"UAV {uid}", _pct(d.get("detector_recall")), _fmt(d.get("false_positives_per_frame"), 3),
                     _unit(d.get("time_to_first_detection_s"), "s", 1),
                     _unit(t.get("time_to_first_confirmation_s"), "s", 1), _pct(t.get("continuity")),
                     _unit(t.get("world_rmse_m"), "m", 2), _fmt(t.get("estimated_vs_gt_precision_at_20px"), 3),
                     _fmt(t.get("estimated_vs_gt_success_auc"), 3)])
    return ("<h3>Detection and tracking</h3>"
            + _table(["UAV", "detector recall", "false detections / frame", "first detection",
                      "first confirmed track", "continuity", "position error (RMS)", "precision at 20 px",
                      "success AUC"], rows, num=set(range(1, 9))))


def _coop(coop: dict) -> str:
    if "error" in coop:
        return f"<h3>Cooperation</h3><p class='err'>{_e(coop['error'])}</p>"
    ho = coop.get("handover") or {}
    cards = [("Target in view (fleet)", _pct(coop.get("fleet_in_view_fraction"))),
             ("First in view", _unit(coop.get("fleet_first_in_view_s"), "s", 1)),
             ("Handovers", _count(ho)),
             ("Assists", _count(coop.get("assist") or {})),
             ("Hand-alongs", _count(coop.get("hand_along") or {})),
             ("Yields", coop.get("yields", "-"))]
    roles = coop.get("time_in_role_s") or {}
    role_names = sorted({r for v in roles.values() for r in v})
    rows = [[f"UAV {u}"] + [_unit(roles[u].get(r), "s", 0) for r in role_names]
            + [_unit((coop.get("in_view_s_by_uav") or {}).get(u), "s", 0)] for u in sorted(roles, key=_int)]
    return ("<h3>Cooperation</h3>" + _cards(cards)
            + (_table(["UAV"] + role_names + ["target in view"], rows, num=set(range(1, len(role_names) + 2)))
               if rows else ""))


def _count(d: dict) -> str:
    if not isinstance(d, dict) or not d:
        return "-"
    a, s = d.get("attempted", d.get("sent")), d.get("succeeded", d.get("successful"))
    return f"{s} of {a}" if a is not None and s is not None else json.dumps(d)[:40]


def _network(net: dict) -> str:
    links = net.get("links") or {}
    rows = []
    for name in sorted(links):
        ln = links[name] or {}
        sent, got = ln.get("sent"), ln.get("delivered")
        pdr = (got / sent) if isinstance(sent, (int, float)) and sent and isinstance(got, (int, float)) else None
        rows.append([name, sent, got, _pct(pdr), _unit(ln.get("latency_ms_p50"), "ms", 1)])
    cards = [("Backend", net.get("backend", "-"))]
    if "sent" in net and "delivered" in net:  # a broadcast is one packet sent, one delivery per receiver
        cards.append(("Packets sent, deliveries", f"{net['sent']}, {net['delivered']}"))
    dropped = net.get("dropped")
    if isinstance(dropped, dict) and dropped:
        cards.append(("Dropped", ", ".join(f"{k} {v}" for k, v in sorted(dropped.items()))))
    return ("<h3>Network</h3>" + _cards(cards)
            + (_table(["link", "sent", "delivered", "delivered share", "latency p50"], rows, num={1, 2, 3, 4})
               if rows else ""))


def _flight(flight: dict) -> str:
    if "error" in flight:
        return f"<h3>Flight</h3><p class='err'>{_e(flight['error'])}</p>"
    rows = []
    for uid in sorted(flight.get("per_uav") or {}, key=_int):
        f = flight["per_uav"][uid]
        passes = f.get("pass_distance_m") or []
        rows.append([f"UAV {uid}", _unit(max(passes) if passes else None, "m", 2), _unit(f.get("hover_rms_m"), "m", 3),
                     _unit(f.get("final_altitude_m"), "m", 2), _unit(f.get("landing_offset_m"), "m", 2),
                     f.get("final_phase")])
    return ("<h3>Flight</h3>"
            + _cards([("Worst pass distance", _unit(flight.get("max_pass_distance_m"), "m", 2)),
                      ("Hover error (RMS)", _unit(flight.get("hover_rms_m"), "m", 3))])
            + _table(["UAV", "worst pass", "hover RMS", "final altitude", "landing offset", "final phase"], rows,
                     num={1, 2, 3, 4}))


def _energy(met: dict) -> str:
    wh = met.get("energy_drawn_wh") or {}
    swaps = met.get("battery_swaps") or []
    per = {}
    for s in swaps:
        per[str(s.get("uav_id"))] = per.get(str(s.get("uav_id")), 0) + 1
    rows = [[f"UAV {u}", _unit(wh[u], "Wh", 1), per.get(u, 0)] for u in sorted(wh, key=_int)]
    return "<h3>Energy</h3>" + _table(["UAV", "energy drawn", "battery swaps"], rows, num={1, 2})


def _plots(out_dir: Path) -> str:
    pngs = sorted(out_dir.glob("*.png"), key=lambda p: (PLOT_ORDER.index(p.name) if p.name in PLOT_ORDER
                                                          else len(PLOT_ORDER), p.name))
    figs = []
    for p in pngs:
        try:
            data = base64.b64encode(p.read_bytes()).decode("ascii")
        except OSError as exc:
            figs.append(f"<p class='err'>{_e(p.name)}: {_e(exc)}</p>")
            continue
        cap = PLOT_CAPTIONS.get(p.name, "")
        figs.append(f"<figure><img alt='{_e(p.name)}' src='data:image/png;base64,{data}'>"
                    f"<figcaption><a href='{_e(p.name)}'>{_e(p.name)}</a>{': ' + _e(cap) if cap else ''}"
                    f"</figcaption></figure>")
    return "".join(figs)


def _timeline(met: dict, status: list, coop: list) -> str:
    end_s = float(met.get("sim_time_s") or 0.0)
    events: list[tuple[float, int, str, str, str]] = []  # (t_s, uav, source, what, detail)
    prev: dict[int, tuple] = {}
    for st in status:
        try:
            uid, t_s = int(st["uav_id"]), st["sim_time_ns"] / 1e9
        except (KeyError, TypeError, ValueError):
            continue
        now = (st.get("mission_phase"), st.get("mode"), st.get("armed"))
        before = prev.get(uid)
        prev[uid] = now
        changes = []
        if before is None or before[0] != now[0]:
            changes.append(f"phase {now[0]}")
        if before is None or before[1] != now[1]:
            changes.append(f"mode {now[1]}")
        if before is None or before[2] != now[2]:
            changes.append("armed" if now[2] else "disarmed")
        if changes:
            events.append((t_s, uid, "status", ", ".join(changes), st.get("detail", "")))
    for e in coop:
        try:
            t_s, uid = float(e["t_s"]), int(e["uav_id"])
        except (KeyError, TypeError, ValueError):
            continue
        extra = {k: v for k, v in e.items() if k not in ("t_s", "uav_id", "event", "role")}
        what = f"role {e.get('role')}" if e.get("event") == "role" else f"{e.get('event')} (role {e.get('role')})"
        events.append((t_s, uid, "cooperation", what,
                       ", ".join(f"{k} {v}" for k, v in sorted(extra.items()))))
    for s in met.get("battery_swaps") or []:
        try:
            events.append((float(s["sim_time_s"]), int(s["uav_id"]), "ground crew", "battery swapped",
                           f"charge before {100 * float(s.get('soc_before', math.nan)):.0f} %"))
        except (KeyError, TypeError, ValueError):
            continue
    for name, detail in (met.get("lost") or {}).items():
        events.append((end_s, _int(name.replace("uav", "")) if name.startswith("uav") else 0, "barrier",
                       f"{name} lost", str(detail)))
    events.append((end_s, 0, "run", f"end: {met.get('end_reason')}", str(met.get("end_detail", ""))))
    events.sort(key=lambda ev: (ev[0], ev[1]))
    svg = _phase_chart(status, end_s)
    rows = [[f"{t:.2f}", f"UAV {u}" if u else "", src, what, detail]
            for t, u, src, what, detail in events[:TIMELINE_ROWS_SHOWN]]
    more = len(events) - TIMELINE_ROWS_SHOWN
    table = _table(["time [s]", "UAV", "from", "event", "detail"], rows, num={0}, cls="events")
    return ((f"<h3>Mission phase and flight mode</h3>{svg}" if svg else "")
            + f"<h3>Events</h3><p class='muted'>{len(events)} events: changes of each UAV's mission phase, "
              "flight mode and arming (status_log.json), cooperative events (coop_log.json), battery swaps, "
              "lost participants and the end of the run, by simulated time.</p>"
            + f"<div class='scroll'>{table}</div>"
            + (f"<p class='muted'>{more} later events not shown: see status_log.json and coop_log.json.</p>"
               if more > 0 else ""))


def _state_label(st: dict) -> str:
    """A UAV's state for the chart: its mission-layer phase (unless idle: a GCS drives it) and flight mode."""
    phase, mode = st.get("mission_phase"), st.get("mode")
    label = f"{phase} · {mode}" if phase not in (None, "", "idle") else str(mode)
    return label if st.get("armed") else f"{label}, disarmed"


def _phase_chart(status: list, end_s: float) -> str:
    """An SVG bar per UAV, coloured by its state over the run (hover: state and times)."""
    spans: dict[int, list[tuple[float, str, str]]] = {}
    for st in status:
        try:
            spans.setdefault(int(st["uav_id"]), []).append((st["sim_time_ns"] / 1e9, _state_label(st),
                                                            str(st.get("mode"))))
        except (KeyError, TypeError, ValueError):
            continue
    if not spans or end_s <= 0:
        return ""
    phases = sorted({p for v in spans.values() for _, p, _ in v})
    color = {p: PHASE_COLORS[i % len(PHASE_COLORS)] for i, p in enumerate(phases)}
    left, width, row = 70, 1000, 26
    n = len(spans)
    h = 30 + n * row + 40
    parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{left + width + 20}' height='{h}' "
             f"role='img' aria-label='mission phase of each UAV over simulated time'>"]
    for i, uid in enumerate(sorted(spans)):
        y = 10 + i * row
        seq = sorted(spans[uid])
        parts.append(f"<text x='0' y='{y + 16}'>UAV {uid}</text>")
        for k, (t0, phase, mode) in enumerate(seq):
            t1 = seq[k + 1][0] if k + 1 < len(seq) else end_s
            x0, x1 = left + width * t0 / end_s, left + width * max(t0, t1) / end_s
            if x1 - x0 <= 0:
                continue
            parts.append(f"<rect x='{x0:.1f}' y='{y}' width='{x1 - x0:.1f}' height='{row - 6}' "
                         f"fill='{color[phase]}'><title>UAV {uid}: {_e(phase)}, "
                         f"{t0:.1f}-{t1:.1f} s</title></rect>")
    axis_y = 10 + n * row
    step = _nice_step(end_s)
    t = 0.0
    while t <= end_s + 1e-9:
        x = left + width * t / end_s
        parts.append(f"<line x1='{x:.1f}' y1='{axis_y - 4}' x2='{x:.1f}' y2='{axis_y + 2}' stroke='#555'/>"
                     f"<text x='{x:.1f}' y='{axis_y + 16}' text-anchor='middle'>{t:g}</text>")
        t += step
    parts.append(f"<text x='{left + width / 2}' y='{axis_y + 32}' text-anchor='middle'>simulated time [s]</text>")
    parts.append("</svg>")
    legend = " ".join(f"<span style='display:inline-block;width:12px;height:12px;background:{color[p]};"
                      f"vertical-align:middle;margin:0 4px 0 10px'></span>{_e(p)}" for p in phases)
    return "".join(parts) + f"<div class='muted'>{legend}</div>"


def _files(out_dir: Path) -> str:
    rrd = sorted(out_dir.glob("*.rrd"))
    rows = [[f"<a href='{_e(p.name)}'>{_e(p.name)}</a>", _size(p), f"<code>rerun {_e(p.name)}</code>"]
            for p in rrd]
    parts = []
    if rows:
        parts.append("<h3>Recordings (Rerun)</h3><p class='muted'>A browser does not open .rrd files: open one with "
                     "the Rerun viewer from this folder (the command beside it), or drag it onto "
                     "<code>rerun</code>'s window.</p>" + _table(["file", "size", "open with"], rows, raw={0, 2}))
    other: list[Path] = []
    for pat in ("*.json", "*.csv", "*.npz", "logs/*", "missions/*"):
        other.extend(p for p in sorted(out_dir.glob(pat)) if p.is_file() and p.name != REPORT_NAME)
    if other:
        rel = [[f"<a href='{_e(p.relative_to(out_dir).as_posix())}'>{_e(p.relative_to(out_dir).as_posix())}</a>",
                _size(p)] for p in other]
        parts.append("<h3>Results and logs</h3>" + _table(["file", "size"], rel, raw={0}))
    return "".join(parts)


# ----- helpers -----
def _page(title: str, sub: str, body: str) -> str:
    return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{_e(title)}</title><style>{CSS}</style></head><body>"
            f"<header><h1>{_e(title)}</h1><div class='sub'>{sub}</div></header>{body}</body></html>\n")


def _load_json(path: Path) -> Any:
    """The file's JSON, or a string saying why not (missing, unreadable)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return f"{path.name} not found"
    except (OSError, ValueError) as exc:
        return f"{path.name}: {type(exc).__name__}: {exc}"


def _e(x: Any) -> str:
    return html.escape("-" if x is None else str(x), quote=True)


def _fmt(x: Any, digits: int) -> str:
    """Plain text (escaped where it is put in the page)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return "-" if x is None else str(x)
    return f"{x:,.{digits}f}"


def _unit(x: Any, unit: str, digits: int) -> str:
    s = _fmt(x, digits)
    return s if s == "-" else f"{s} {unit}"


def _pct(x: Any) -> str:
    return "-" if not isinstance(x, (int, float)) or isinstance(x, bool) else f"{100 * x:.2f} %"


def _int(s: Any) -> int:
    try:
        return int(s)
    except (TypeError, ValueError):
        return 0


def _size(p: Path) -> str:
    try:
        n = p.stat().st_size
    except OSError:
        return "-"
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return "-"


def _nice_step(span: float) -> float:
    raw = span / 10.0
    p = 10.0 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    for f in (1.0, 2.0, 5.0, 10.0):
        if f * p >= raw:
            return f * p
    return 10.0 * p


def _cards(items: Iterable[tuple[str, Any]]) -> str:
    return "<div class='cards'>" + "".join(f"<div class='card'><div class='v'>{_e(v)}</div>"
                                           f"<div class='k'>{_e(k)}</div></div>" for k, v in items) + "</div>"


def _kv(rows: Iterable[tuple[str, Any]], warn: set[str] = frozenset()) -> str:
    return "<table class='kv'>" + "".join(
        f"<tr><th>{_e(k)}</th><td{' class=err' if k in warn else ''}>{_e(v)}</td></tr>" for k, v in rows) + "</table>"


def _table(head: list[str], rows: list[list[Any]], num: set[int] = frozenset(), raw: set[int] = frozenset(),
           cls: str = "") -> str:
    """A table of plain-text cells (escaped here) except the columns in ``raw`` (HTML made in this
    module); ``num``: right-aligned columns; ``cls``: its CSS class."""
    def cell(tag: str, i: int, v: str) -> str:
        return f"<{tag}{' class=num' if i in num else ''}>{v}</{tag}>"

    out = [f"<table{f' class={cls}' if cls else ''}><tr>" + "".join(cell("th", i, _e(h)) for i, h in enumerate(head)) + "</tr>"]
    for r in rows:
        out.append("<tr>" + "".join(cell("td", i, v if i in raw else _e(v)) for i, v in enumerate(r)) + "</tr>")
    return "".join(out) + "</table>"
