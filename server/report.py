"""A finished run's report as one self-contained HTML document, for the lab notebook.

The same document is the dashboard's report page (``#/jobs/<id>/report`` shows its ``<main>``) and
the file to download (``GET /api/jobs/{id}/report.html``): parameters, outcome, powder per region,
per pass (peak force, what cut it), the force chart, and the event log with who and when. Nothing
in it refers outside the file: its styles are inlined (``web/report.css``), its chart is an inline
SVG, it runs no script. Every text a person or a run wrote is escaped.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from server.models import Job, JobEvent
from server.schemas import JobPublic
from workflows.files import read_json, read_jsonl

KIND_WORDS = {"scrape": "Scraping run", "train": "Training", "evaluate": "Evaluation"}
STATE_WORDS = {"needs_attention": "needs attention"}
# Parameters given in metres by the API, shown in millimetres (as the forms take them).
LENGTHS_M = {
    "vial.inner_radius", "vial.wall_thickness", "vial.height", "vial.floor_thickness",
    "scraper.length", "scraper.blade_length", "scraper.blade_width", "scraper.blade_thickness",
    "scraper.handle_radius", "powder.z_min", "powder.z_max",
}  # fmt: skip
CUT_WORDS = {
    None: "not cut",
    "force_limit": "|Fz| limit (along the tool)",
    "total_force_limit": "total force limit",
    "stuck": "stuck scraper",
    "abort": "aborted",
    "toppled": "vial toppled",
}
MAX_CHART_POINTS = 1500
NONE = "\u2013"  # an en dash: no value


def esc(value: Any) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def when(moment: datetime | None) -> str:
    """A ``<time>`` with date, time and time zone (UTC here; the dashboard shows it in the reader's zone)."""
    if moment is None:
        return NONE
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    utc = moment.astimezone(UTC)
    return f'<time datetime="{utc.isoformat()}">{utc.strftime("%d %b %Y, %H:%M:%S UTC")}</time>'


def percent(fraction: Any, digits: int = 1) -> str:
    return f"{fraction * 100:.{digits}f} %" if isinstance(fraction, int | float) and math.isfinite(fraction) else NONE


def number(value: Any, digits: int = 2, unit: str = "") -> str:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        return NONE
    text = f"{value:.{digits}f}".rstrip("0").rstrip(".") if digits else f"{value:.0f}"
    return f"{text} {unit}".strip()


def duration(seconds: Any) -> str:
    if not isinstance(seconds, int | float) or not math.isfinite(seconds):
        return NONE
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    m, s = divmod(s, 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


def flatten(params: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested parameters as (dotted name, value) rows; lists of objects (faults, stages) stay whole."""
    rows: list[tuple[str, Any]] = []
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows.extend(flatten(value, f"{name}."))
        else:
            rows.append((name, value))
    return rows


def param_value(name: str, value: Any) -> str:
    if name in LENGTHS_M and isinstance(value, int | float):
        return f"{value * 1000:.4g} mm"
    if name == "faults" and isinstance(value, list):
        if not value:
            return "none"
        return "; ".join(
            f"stuck in region {f['region'] + 1}, pass {f['pass'] + 1}" for f in value if isinstance(f, dict)
        )
    if name == "only_regions" and isinstance(value, list):
        return ", ".join(str(r + 1) for r in value) + " (counted from 1)"
    if value is None:
        return NONE
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list):
        return ", ".join(esc(v) if not isinstance(v, dict) else esc(v.get("name", v)) for v in value)
    return esc(value)


UNIT_SUFFIXES = {"_n": " (N)", "_s": " (s)", "_deg": " (°)"}


def param_label(name: str) -> str:
    """``scraper.blade_length`` -> "scraper · blade length"; ``force_limit_n`` -> "force limit (N)"."""
    parts = name.split(".")
    last = parts[-1]
    for suffix, unit in UNIT_SUFFIXES.items():
        if last.endswith(suffix):
            last = last.removesuffix(suffix) + unit
            break
    return " · ".join(part.replace("_", " ") for part in [*parts[:-1], last])


def table(caption: str, head: Sequence[str], rows: Iterable[Sequence[str]], numeric: Sequence[int] = ()) -> str:
    """A table whose cells are already HTML (escaped by the caller)."""
    heads = "".join(f'<th scope="col"{" class=num" if i in numeric else ""}>{esc(c)}</th>' for i, c in enumerate(head))
    body = "".join(
        "<tr>" + "".join(f"<td{' class=num' if i in numeric else ''}>{c}</td>" for i, c in enumerate(row)) + "</tr>"
        for row in rows
    )
    return f"<table><caption>{esc(caption)}</caption><thead><tr>{heads}</tr></thead><tbody>{body}</tbody></table>"


def force_chart(frames: list[dict[str, Any]], limit: float | None, total_limit: float | None) -> str:
    """|F| and |Fz| against simulated time as an inline SVG, with the limits dashed."""
    points = [
        (float(f["sim_time"]), math.hypot(*f["force"][:3]), abs(float(f["force"][2])))
        for f in frames
        if isinstance(f.get("force"), list) and len(f["force"]) >= 3 and isinstance(f.get("sim_time"), int | float)
    ]
    if not points:
        return '<p class="note">No force readings were recorded.</p>'
    step = max(1, math.ceil(len(points) / MAX_CHART_POINTS))
    points = points[::step]
    w, h, left, right, top, bottom = 760, 260, 56, 14, 12, 40
    t0, t1 = points[0][0], points[-1][0]
    fmax = max([p[1] for p in points] + [limit or 0, total_limit or 0, 1.0]) * 1.08

    def x(t: float) -> float:
        return left + (t - t0) / ((t1 - t0) or 1.0) * (w - left - right)

    def y(f: float) -> float:
        return top + (1 - f / fmax) * (h - top - bottom)

    def path(index: int) -> str:
        return " ".join(f"{'M' if i == 0 else 'L'}{x(p[0]):.1f},{y(p[index]):.1f}" for i, p in enumerate(points))

    grid = []
    tick = next((s for s in (1, 2, 5, 10, 20, 25, 50, 100, 200, 500) if s >= fmax / 5), 1000)
    for value in range(0, int(fmax) + 1, tick):
        grid.append(
            f'<line x1="{left}" x2="{w - right}" y1="{y(value):.1f}" y2="{y(value):.1f}" stroke="#e3e6ea"/>'
            f'<text x="{left - 6}" y="{y(value) + 4:.1f}" text-anchor="end" font-size="11" '
            f'fill="#4f5863">{value}</text>'
        )
    limits = []
    for line, label, colour in ((limit, "|Fz| limit", "#a61b1b"), (total_limit, "|F| limit", "#6b3a00")):
        if line:
            limits.append(
                f'<line x1="{left}" x2="{w - right}" y1="{y(line):.1f}" y2="{y(line):.1f}" stroke="{colour}" '
                f'stroke-dasharray="7 4" stroke-width="1.5"/><text x="{w - right - 4}" y="{y(line) - 4:.1f}" '
                f'text-anchor="end" font-size="11" font-weight="600" fill="{colour}">'
                f"{label} {number(line, 1)} N</text>"
            )
    return (
        f'<figure class="report-chart"><svg viewBox="0 0 {w} {h}" role="img" '
        f'aria-label="Force on the blade against simulated time: |F| and |Fz|, with the limits" '
        f'xmlns="http://www.w3.org/2000/svg">{"".join(grid)}'
        f'<rect x="{left}" y="{top}" width="{w - left - right}" height="{h - top - bottom}" '
        'fill="none" stroke="#b9c0c8"/>'
        f'<path d="{path(1)}" fill="none" stroke="#1f5fbf" stroke-width="1.5"/>'
        f'<path d="{path(2)}" fill="none" stroke="#17663a" stroke-width="1.5"/>{"".join(limits)}'
        f'<text x="{(left + w - right) / 2}" y="{h - 8}" text-anchor="middle" font-size="12" fill="#3a424b">'
        f"simulated time (s), {number(t0, 1)} to {number(t1, 1)}</text>"
        f'<text x="14" y="{(top + h - bottom) / 2}" text-anchor="middle" font-size="12" fill="#3a424b" '
        f'transform="rotate(-90 14 {(top + h - bottom) / 2})">force (N)</text></svg>'
        '<figcaption><span class="swatch" style="border-color:#1f5fbf"></span>|F| (total) '
        '<span class="swatch" style="border-color:#17663a"></span>|Fz| (along the tool: the blade\'s drag; world z, '
        "the tool's axis held vertical)</figcaption></figure>"
    )


def scrape_sections(job: Job, summary: dict[str, Any], frames: list[dict[str, Any]]) -> list[str]:
    params = job.params
    per_region = summary.get("per_region") or []
    per_pass = summary.get("per_pass") or []
    regions = table(
        "Powder per region (regions counted from 1, as on the run's page)",
        ["Region", "Passes", "Reached the bottom", "Powder removed"],
        (
            [
                esc(r.get("region", 0) + 1),
                esc(r.get("passes")),
                esc(r.get("reached_goal")),
                percent(r.get("powder_removed")),
            ]
            for r in per_region
        ),
        numeric=(1, 2, 3),
    )
    passes = table(
        "Every pass: peak forces and what cut it",
        [
            "Region",
            "Pass",
            "Reached the bottom",
            "Peak |F|",
            "Peak |Fz|",
            "In contact",
            "Powder removed",
            "Cut by",
            "After a reset",
        ],
        (
            [
                esc(p.get("region", 0) + 1),
                esc(p.get("pass_index", 0) + 1),
                "yes" if p.get("reached_goal") else "no",
                number(p.get("peak_force_n"), 1, "N"),
                number(p.get("peak_fz_n"), 1, "N"),
                percent(p.get("contact_ratio"), 0),
                percent(p.get("powder_removed")),
                esc(CUT_WORDS.get(p.get("cut_by"), str(p.get("cut_by")).replace("_", " "))),
                "yes" if p.get("resumed_after_reset") else "",
            ]
            for p in per_pass
        ),
        numeric=(0, 1, 3, 4, 5, 6),
    )
    chart = force_chart(frames, params.get("force_limit_n"), params.get("total_force_limit_n"))
    return [
        section("powder", "Powder per region", regions if per_region else '<p class="note">No region was scraped.</p>'),
        section("passes", "Passes", passes if per_pass else '<p class="note">No pass was completed.</p>'),
        section("forces", "Forces", chart),
    ]


def training_sections(job: Job) -> list[str]:
    from server.jobs.metrics import training_metrics

    metrics = training_metrics(Path(job.run_dir), job.params)
    rows = []
    for seed, data in metrics["seeds"].items():
        evals = data["evals"]
        last = evals[-1] if evals else {}
        best = max((e.get("success_rate", 0) for e in evals), default=None)
        rows.append(
            [
                esc(seed.replace("seed_", "")),
                esc(len(evals)),
                percent(last.get("success_rate"), 0),
                percent(best, 0),
                esc(last.get("steps", NONE)),
            ]
        )
    body = table(
        "Evaluations per seed",
        ["Seed", "Evaluations", "Last success", "Best success", "Steps"],
        rows,
        numeric=(1, 2, 3, 4),
    )
    return [section("learning", "Learning", body if rows else '<p class="note">No evaluation was recorded.</p>')]


def evaluation_sections(job: Job) -> list[str]:
    result = read_json(Path(job.run_dir) / "result.json") or {}
    episodes = result.get("per_episode") or []
    rows = (
        [esc(i + 1), "yes" if e.get("success") else "no", number(e.get("return"), 2), esc(e.get("length", NONE))]
        for i, e in enumerate(episodes)
    )
    body = table("Episodes", ["Episode", "Success", "Return", "Steps"], rows, numeric=(0, 2, 3))
    return [section("episodes", "Episodes", body if episodes else '<p class="note">No episode was recorded.</p>')]


def section(key: str, title: str, body: str) -> str:
    heading = f'<h2 id="h-{key}">{esc(title)}</h2>'
    return f'<section class="report-section" id="report-{key}" aria-labelledby="h-{key}">{heading}{body}</section>'


def outcome_rows(job: Job, public: JobPublic) -> list[tuple[str, str]]:
    result = job.result or {}
    rows = [
        ("State", esc(STATE_WORDS.get(job.state, job.state))),
        ("Why it ended", esc(result.get("reason") or job.exit_reason or NONE)),
    ]
    if job.kind == "scrape":
        if result.get("powder_measured") is False:
            rows.append(("Powder recovered", "not measured: this robot has no sensor for it"))
        else:
            met = result.get("target_met")
            if met is None:
                verdict = ""
            elif met:
                verdict = " (target met)"
            elif result.get("passes_cut"):
                verdict = " (target not met: passes were cut by a force limit)"
            else:
                verdict = " (target not met)"
            rows.append(
                (
                    "Powder recovered",
                    f"{percent(result.get('powder_recovered'))} of a target of "
                    f"{percent(result.get('powder_target'), 0)}{verdict}",
                )
            )
        rows.append(
            ("Passes", f"{esc(result.get('passes_done', NONE))} done, {esc(result.get('passes_cut', NONE))} cut short")
        )
        rows.append(("Simulated time", duration(result.get("sim_time_s"))))
    if job.kind == "evaluate":
        rows.append(("Success within the force limits", percent(result.get("success_rate"), 0)))
        if result.get("goal_rate") is not None:
            rows.append(("Reached the goal (force not counted)", percent(result.get("goal_rate"), 0)))
            rows.append(
                (
                    "Episodes over the |Fz| / |F| limit",
                    f"{percent(result.get('over_fz_limit'), 0)} / {percent(result.get('over_limit'), 0)}",
                )
            )
    rows.append(("Running time (wall clock)", duration(public.duration_s)))
    return rows


def render_report(job: Job, events: Sequence[JobEvent], public: JobPublic, stylesheet: str, now: datetime) -> str:
    run_dir = Path(job.run_dir)
    title = f"{KIND_WORDS.get(job.kind, job.kind)} {job.name or job.id}"
    about = [
        ("Job", f"<code>{esc(job.id)}</code>"),
        ("Name", esc(job.name or NONE)),
        ("Sample / vial id", esc(job.sample or NONE)),
        ("Kind", esc(KIND_WORDS.get(job.kind, job.kind))),
        ("Robot", esc(public.robot.name if public.robot else NONE)),
        ("Submitted", f"{when(job.created_at)} by {esc(job.submitted_by)}"),
        ("Started", when(job.started_at)),
        ("Ended", when(job.finished_at)),
    ]

    def pairs(rows: Iterable[tuple[str, str]]) -> str:
        return '<dl class="report-pairs">' + "".join(f"<dt>{esc(k)}</dt><dd>{v}</dd>" for k, v in rows) + "</dl>"

    notes = f'<p class="report-notes">{esc(job.notes)}</p>' if job.notes else ""
    params = table(
        "Parameters as the run was given them (lengths in millimetres; regions and passes counted from 1)",
        ["Parameter", "Value"],
        ([esc(param_label(k)), param_value(k, v)] for k, v in flatten(job.params)),
    )
    if job.kind == "scrape":
        summary = read_json(run_dir / "summary.json")
        frames = [m for m in read_jsonl(run_dir / "messages.jsonl") if m.get("type") == "telemetry"]
        specific = scrape_sections(job, summary if isinstance(summary, dict) else {}, frames)
    elif job.kind == "train":
        specific = training_sections(job)
    else:
        specific = evaluation_sections(job)
    log = table(
        "Every event, oldest first",
        ["When", "What", "Who", "Message"],
        (
            [
                when(e.created_at),
                f'<span data-kind="{esc(e.kind)}">{esc(e.kind.replace("_", " "))}</span>',
                esc(e.by or ""),
                f'<span class="event-message">{esc(e.message)}</span>',
            ]
            for e in events
        ),
    )
    body = "".join(
        [
            f'<header class="report-head"><p class="report-kicker">scrapelab run report</p><h1>{esc(title)}</h1>'
            f"{pairs(about)}{notes}</header>",
            section("outcome", "Outcome", pairs(outcome_rows(job, public))),
            section("parameters", "Parameters", params),
            *specific,
            section("events", "Event log", log),
            f'<p class="report-foot">Written by scrapelab at {when(now)} from the job\'s own records.</p>',
        ]
    )
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)} · report</title><style>{stylesheet}</style></head>"
        f'<body class="report-file"><main class="report" id="report" data-job="{esc(job.id)}">'
        f"{body}</main></body></html>"
    )
