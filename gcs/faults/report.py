"""The campaign's answer: the verdict table (terminal), ``faults.json`` and an HTML report with per-case plots.

:func:`table_rows` is the one rendering of the table (the terminal's rich table and the HTML
use it; two runs of the same seed give the same rows). Wall times are not in the rows: they
are the one figure that is not a function of the seed (they are in ``faults.json`` and in the
footer).
"""

from __future__ import annotations

import html
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["COLUMNS", "table_rows", "markdown_table", "write_html", "write_json", "write_markdown", "print_table",
           "deterministic_figures"]

COLUMNS = ("#", "case", "expect", "verdict", "survived", "modes (s)", "frames gen/dlv/rcv",
           "cmds sent/exec/2x/ref", "drops down/up", "sensor faults")

UNAVAILABLE = "unavailable"


def _n(v: Any, fmt: str = "{:g}") -> str:
    if v is None:
        return "-"
    if v == UNAVAILABLE:
        return "n/a"
    if isinstance(v, float):
        return fmt.format(v)
    return str(v)


def _survived(f: dict) -> str:
    sv = f.get("survived") or {}
    if not sv:
        return "n/a"
    mark = "yes" if sv.get("survived") else "NO"
    return (f"{mark} {_n(sv.get('min_altitude_m'), '{:.0f}')} m, n {_n(sv.get('max_load_factor'), '{:.2f}')}, "
            f"{_n(sv.get('max_bank_deg'), '{:.0f}')}°")


def _modes(f: dict) -> str:
    mt = f.get("mode_time_s")
    if not isinstance(mt, dict):
        return "n/a"
    return " ".join(f"{k}:{v:.0f}" for k, v in sorted(mt.items(), key=lambda kv: -kv[1]) if v)


def _frames(f: dict) -> str:
    fr = f.get("frames") or {}
    if not fr:
        return "n/a"
    return "/".join(_n(fr.get(k)) for k in ("generated_on_board", "delivered_by_radio", "received_by_station"))


def _cmds(f: dict) -> str:
    c = f.get("commands") or {}
    if not c:
        return "n/a"
    text = "/".join(_n(c.get(k)) for k in ("sent", "executed", "executed_twice", "refused"))
    reasons = sorted({r.get("reason") or r.get("state") for r in c.get("refused_reasons") or []} - {None})
    return text + (f" ({', '.join(reasons)})" if reasons else "")


def _drops(f: dict) -> str:
    d = f.get("link_drops")
    if not isinstance(d, dict):
        return "n/a"

    def side(x: dict, corrupted: Any) -> str:
        bits = [f"{k.replace('out_of_contact', 'ooc').replace('queue_full', 'full')} {v}"
                for k, v in sorted(x.items()) if v]
        if corrupted:
            bits.append(f"ber {corrupted}")
        return ", ".join(bits) or "0"

    return f"{side(d.get('down') or {}, d.get('down_corrupted'))} / {side(d.get('up') or {}, d.get('up_corrupted'))}"


def _sensors(f: dict) -> str:
    rows = f.get("sensor_faults") or []
    out = []
    for r in rows:
        if r.get("detected") == UNAVAILABLE:
            out.append(f"{r['unit']} {r['type']}: n/a")
        elif r.get("detected"):
            out.append(f"{r['unit']} {r['type']}: {r['delay_s']:.2f} s")
        else:
            out.append(f"{r['unit']} {r['type']}: MISSED")
    return "; ".join(out) or "-"


def table_rows(results: list[dict]) -> list[list[str]]:
    """One row of strings per case, in case order (COLUMNS)."""
    rows = []
    for r in results:
        f = r.get("figures") or {}
        verdict = r["verdict"] + ("" if r.get("matches") else " (UNEXPECTED)")
        rows.append([str(r["index"]), r["case"], r["expect"], verdict, _survived(f), _modes(f), _frames(f),
                     _cmds(f), _drops(f), _sensors(f)])
    return rows


def deterministic_figures(result: dict) -> dict:
    """The figures that must be equal for the same seed on any executor: everything but the
    wall times, the run folder and the ground's receive-time-stamped plot series."""
    f = json.loads(json.dumps(result.get("figures") or {}, default=str))
    return {"case": result["case"], "verdict": result["verdict"], "reasons": result.get("reasons"),
            "figures": f, "sim_s": result.get("sim_s")}


def print_table(results: list[dict], footer: str, console: Any = None) -> None:
    from rich.console import Console
    from rich.table import Table

    console = console or Console(width=None if sys.stdout.isatty() else 200)
    table = Table(show_lines=False)
    for c in COLUMNS:
        table.add_column(c, overflow="fold")
    for r, row in zip(results, table_rows(results)):
        style = None if r.get("matches") else "bold red"
        table.add_row(*row, style=style)
    console.print(table)
    for r in results:
        if not r.get("matches") or r["verdict"] == "fail":
            why = "; ".join(r.get("reasons") or []) or "as expected"
            console.print(f"  {r['case']}: {r['verdict']} (expected {r['expect']}): {why}", markup=False,
                          highlight=False)
    console.print(footer, markup=False, highlight=False)


def markdown_table(results: list[dict], info: dict) -> str:
    """The verdict table as Markdown (the columns, then each case's sim and wall time), with
    the command, the date and the summary that produced it: for the docs."""
    head = [*COLUMNS[1:], "sim", "wall"]
    lines = [f"`{info.get('command', 'sailplane faults')}`, {info.get('date', '')}: {info.get('summary', '')}", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r, row in zip(results, table_rows(results)):
        cells = [*row[1:], _n(r.get("sim_s"), "{:.0f} s"), _n(r.get("wall_s"), "{:.0f} s")]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def write_markdown(results: list[dict], directory: Path, info: dict) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "faults.md"
    path.write_text(markdown_table(results, info))
    return path


def write_json(results: list[dict], directory: Path, info: dict) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "faults.json"
    cases = [{k: v for k, v in r.items() if k != "series"} for r in results]
    path.write_text(json.dumps({**info, "columns": list(COLUMNS), "table": table_rows(results), "cases": cases},
                               indent=1, default=str))
    return path


def _plot(result: dict, path: Path) -> bool:
    """Altitude, airspeed and mode over sim time: truth (plant sample time) and telemetry
    (the ground's receive time); faults as vertical lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.get("series") or {}
    truth, tel, modes = s.get("truth") or [], s.get("telemetry") or [], s.get("modes") or []
    if not (truth or tel):
        return False
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    if truth:
        axes[0].plot([p[0] for p in truth], [p[1] for p in truth], lw=1, label="truth")
        axes[1].plot([p[0] for p in truth], [p[2] for p in truth], lw=1, label="truth")
    if tel:
        axes[0].plot([p[0] for p in tel], [p[1] for p in tel], ".", ms=2, label="telemetry (received)")
        axes[1].plot([p[0] for p in tel], [p[2] for p in tel], ".", ms=2, label="telemetry (received)")
    if modes:
        names = list(dict.fromkeys(m[1] for m in modes))
        end = max([p[0] for p in truth] + [p[0] for p in tel] + [modes[-1][0]])
        xs = [m[0] for m in modes] + [end]
        ys = [names.index(m[1]) for m in modes]
        axes[2].step(xs, ys + ys[-1:], where="post")
        axes[2].set_yticks(range(len(names)), names)
    axes[0].set_ylabel("altitude m")
    axes[1].set_ylabel("airspeed m/s")
    axes[2].set_ylabel("mode (telemetry)")
    axes[2].set_xlabel("sim time s")
    for f in result.get("faults") or []:
        for ax in axes:
            ax.axvline(f["at"], color="red", lw=0.8, alpha=0.6)
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title(f"{result['case']}: {result['verdict']}")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return True


def write_html(results: list[dict], directory: Path, info: dict) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results)
    e = html.escape
    parts = [f"<!doctype html><meta charset='utf-8'><title>{e(info.get('matrix', 'faults'))}</title>",
             "<style>body{font-family:sans-serif;margin:1em}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:2px 6px;font-size:13px}tr.bad{background:#fdd}"
             "pre{font-size:12px;background:#f6f6f6;padding:6px}</style>",
             f"<h1>Fault campaign {e(str(info.get('matrix')))}</h1>",
             f"<p>{e(str(info.get('command', '')))} &middot; {e(str(info.get('date', '')))} &middot; "
             f"{e(str(info.get('summary', '')))}</p>",
             "<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in COLUMNS) + "</tr>"]
    for r, row in zip(results, rows):
        cls = "" if r.get("matches") else " class='bad'"
        cells = "".join(f"<td>{e(c)}</td>" if i != 1 else f"<td><a href='#{e(r['case'])}'>{e(c)}</a></td>"
                        for i, c in enumerate(row))
        parts.append(f"<tr{cls}>{cells}</tr>")
    parts.append("</table>")
    for r in results:
        parts.append(f"<h2 id='{e(r['case'])}'>{r['index']}. {e(r['case'])}: {e(r['verdict'])} "
                     f"(expected {e(r['expect'])})</h2>")
        if r.get("reasons"):
            parts.append("<ul>" + "".join(f"<li>{e(x)}</li>" for x in r["reasons"]) + "</ul>")
        png = directory / f"case-{r['index']}.png"
        try:
            if _plot(r, png):
                parts.append(f"<img src='{png.name}' alt='{e(r['case'])}'>")
        except Exception as exc:  # a plot is a by-product: never lose the report for it
            parts.append(f"<p>plot failed: {e(type(exc).__name__)}: {e(str(exc))}</p>")
        seq = r.get("sequence") or {}
        if seq.get("steps"):
            parts.append("<table><tr><th>step</th><th>name</th><th>kind</th><th>end s</th><th>status</th>"
                         "<th>detail</th></tr>")
            for s in seq["steps"]:
                end = "" if s.get("ended_s") is None else f"{s['ended_s']:.1f}"
                parts.append(f"<tr><td>{s['step']}</td><td>{e(s['name'])}</td><td>{e(s['kind'])}</td>"
                             f"<td>{end}</td><td>{e(s['status'])}</td><td>{e(s['detail'])}</td></tr>")
            parts.append("</table>")
        parts.append("<pre>" + e(json.dumps(r.get("figures") or {}, indent=1, default=str)) + "</pre>")
        wall = r.get("wall_s")
        parts.append(f"<p>run folder {e(str(r.get('run_dir')))}; {_n(r.get('sim_s'))} s sim in "
                     f"{'-' if wall is None or not math.isfinite(wall) else f'{wall:.1f}'} s wall</p>")
    path = directory / "index.html"
    path.write_text("\n".join(parts))
    return path
