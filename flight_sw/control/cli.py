"""``python -m flight_sw design [--json]``: the gain schedule's margins report."""

from __future__ import annotations

import argparse
import json
import math
import sys

from flight_sw.control.design import LOOPS, design_report

__all__ = ["design_cli", "format_table"]


def format_table(report: list[dict]) -> str:
    """Human-readable margins table: one line per flight condition and loop."""
    lines = [f"{'alt m':>6} {'rho kg/m3':>9} {'V m/s':>6}  {'loop':<15}{'GM dB':>7}{'PM deg':>8}{'wc rad/s':>9}"]
    fmt = lambda x, spec: "inf" if x is None or not math.isfinite(x) else format(x, spec)  # noqa: E731
    for point in report:
        for name in LOOPS:
            m = point["loops"][name]
            lines.append(f"{point['altitude_m']:6.0f} {point['density_kg_m3']:9.5f} {point['airspeed_m_s']:6.1f}  "
                         f"{name:<15}{fmt(m['gm_db'], '7.1f'):>7}{fmt(m['pm_deg'], '8.1f'):>8}"
                         f"{fmt(m['wc_rad_s'], '9.2f'):>9}")
    gms = [abs(p["loops"][n]["gm_db"]) for p in report for n in LOOPS if p["loops"][n]["gm_db"] is not None]
    pms = [p["loops"][n]["pm_deg"] for p in report for n in LOOPS if p["loops"][n]["pm_deg"] is not None]
    lines.append(f"minimum over {len(report)} flight conditions: GM {min(gms):.1f} dB, PM {min(pms):.1f} deg")
    return "\n".join(lines)


def design_cli(argv: list[str] | None = None, params=None, prog: str = "python -m flight_sw design") -> int:
    """Print the schedule's margins (JSON list with ``--json``, else a table). Returns 0."""
    parser = argparse.ArgumentParser(prog=prog,
                                     description="Design the attitude gain schedule and print its stability margins.")
    parser.add_argument("--json", action="store_true", help="print a JSON list, one object per flight condition")
    args = parser.parse_args(argv)
    report = design_report(params)
    if args.json:
        json.dump(report, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(format_table(report))
    return 0
