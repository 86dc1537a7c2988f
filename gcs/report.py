"""Sequence report plots: altitude, airspeed, total energy, bank angle and link state vs sim time.

``write_plots(history, directory, report=None) -> [Path]`` draws from the station's
history recorder (``Station.history``: samples of sim time, altitude, airspeed, total
energy, bank angle, in-contact flag) with matplotlib's Agg backend (no display needed).
Step boundaries of the report, when given, are drawn as faint vertical lines.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = ["history_columns", "write_plots"]

COLUMNS = ("time_s", "altitude_m", "airspeed_m_s", "total_energy_j", "bank_rad", "in_contact")
_ALIASES = {
    "time_s": ("time_s", "sim_time_s", "t_s", "t", "time"),
    "altitude_m": ("altitude_m", "alt_m", "altitude"),
    "airspeed_m_s": ("airspeed_m_s", "va_m_s", "airspeed"),
    "total_energy_j": ("total_energy_j", "energy_j", "energy"),
    "bank_rad": ("bank_rad", "roll_rad", "bank"),
    "in_contact": ("in_contact", "contact", "link_up"),
}
_US_ALIASES = ("time_us", "sim_time_us", "t_us")


def _pick(row: dict, col: str) -> Any:
    for name in _ALIASES[col]:
        if name in row:
            return row[name]
    if col == "time_s":
        for name in _US_ALIASES:
            if name in row and row[name] is not None:
                return row[name] * 1e-6
    return None


def _rows(history: Any) -> list:
    for attr in ("samples", "rows"):
        v = getattr(history, attr, None)
        if v is not None:
            v = v() if callable(v) else v
            return list(v)
    for attr in ("as_dict", "to_dict", "columns"):
        fn = getattr(history, attr, None)
        if callable(fn):
            cols = fn()
            if isinstance(cols, dict):
                return [dict(zip(cols, vals, strict=False)) for vals in zip(*cols.values(), strict=False)]
    if isinstance(history, dict):
        return [dict(zip(history, vals, strict=False)) for vals in zip(*history.values(), strict=False)]
    return list(history)


def history_columns(history: Any) -> dict[str, list]:
    """The recorder's samples as columns ``COLUMNS`` (None where a sample lacks a value)."""
    out: dict[str, list] = {c: [] for c in COLUMNS}
    for row in _rows(history):
        if hasattr(row, "_asdict"):
            row = row._asdict()
        elif not isinstance(row, dict) and hasattr(row, "__dataclass_fields__"):
            row = {k: getattr(row, k) for k in row.__dataclass_fields__}
        if isinstance(row, dict):
            vals = [_pick(row, c) for c in COLUMNS]
        else:
            vals = list(row)[: len(COLUMNS)]
            vals += [None] * (len(COLUMNS) - len(vals))
        for c, v in zip(COLUMNS, vals, strict=True):
            out[c].append(v)
    return out


def _num(v: Any) -> float:
    if v is None or isinstance(v, bool) and False:
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def write_plots(history: Any, directory: str | Path, report: Any = None) -> list[Path]:
    """Five PNGs (altitude, airspeed, energy, bank, link) plus ``overview.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    cols = history_columns(history)
    t = [_num(v) for v in cols["time_s"]]
    series = [
        ("altitude", "altitude (m)", [_num(v) for v in cols["altitude_m"]]),
        ("airspeed", "airspeed (m/s)", [_num(v) for v in cols["airspeed_m_s"]]),
        ("energy", "total energy (kJ)", [_num(v) * 1e-3 for v in cols["total_energy_j"]]),
        ("bank", "bank angle (deg)", [math.degrees(_num(v)) for v in cols["bank_rad"]]),
        ("link", "link in contact (1 = up)", [math.nan if v is None else float(bool(v)) for v in cols["in_contact"]]),
    ]
    marks = []
    if report is not None:
        marks = [s.started_s for s in getattr(report, "steps", []) if getattr(s, "started_s", None) is not None]
    paths = []
    fig_all, axes = plt.subplots(len(series), 1, sharex=True, figsize=(10, 12))
    for (stem, label, y), ax_all in zip(series, axes, strict=True):
        fig, ax = plt.subplots(figsize=(8, 3.2))
        for a in (ax, ax_all):
            if stem == "link":
                a.step(t, y, where="post")
                a.set_ylim(-0.1, 1.1)
            else:
                a.plot(t, y, linewidth=1.0)
            for m in marks:
                a.axvline(m, color="0.8", linewidth=0.6, zorder=0)
            a.set_ylabel(label)
            a.grid(True, alpha=0.3)
        ax.set_xlabel("sim time (s)")
        ax.set_title(f"{getattr(report, 'sequence', '')} {label}".strip())
        fig.tight_layout()
        path = directory / f"{stem}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    axes[-1].set_xlabel("sim time (s)")
    fig_all.tight_layout()
    path = directory / "overview.png"
    fig_all.savefig(path, dpi=80)
    plt.close(fig_all)
    paths.append(path)
    return paths
