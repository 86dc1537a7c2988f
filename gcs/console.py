"""The operator console: what the station knows, as a line or as a live (rich) panel.

Shows mode, altitude, airspeed, total energy, bank, the link (in contact, one-way latency,
queues) and the deep-space command statuses, each from the station's own telemetry
(``gcs.station.Station``), never from ground truth.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["line", "panel"]


def _fmt(value: Any, spec: str, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:{spec}}{unit}"


def line(station) -> str:
    """One console line (headless mode)."""
    s = station.state()
    energy = s.get("total_energy_j")
    bank = s.get("bank_rad")
    contact = s.get("in_contact")
    link = "up" if contact else "down" if contact is not None else "?"
    pending = [c for c in station.commands if not c.done]
    return (f"t={station.sim_time_us * 1e-6:8.1f} s  {s.get('mode') or '?':7s}  "
            f"alt {_fmt(s.get('altitude_m'), '7.0f', ' m')}  Va {_fmt(s.get('airspeed_m_s'), '5.1f', ' m/s')}  "
            f"E {_fmt(energy * 1e-3 if energy is not None else None, '6.1f', ' kJ')}  "
            f"bank {_fmt(math.degrees(bank) if bank is not None else None, '5.1f', '°')}  "
            f"link {link} {_fmt(s.get('one_way_latency_s'), '.1f', ' s')}  "
            f"commands {len(station.commands) - len(pending)} done / {len(pending)} open")


def panel(station):
    """A rich renderable: vehicle, link and command tables."""
    from rich.console import Group
    from rich.table import Table

    s = station.state()
    vehicle = Table(title=f"vehicle  (sim {station.sim_time_us * 1e-6:.1f} s)", show_header=False)
    energy = s.get("total_energy_j")
    bank = s.get("bank_rad")
    for name, value in (
        ("mode", s.get("mode") or "?"),
        ("altitude", _fmt(s.get("altitude_m"), ".0f", " m")),
        ("airspeed", _fmt(s.get("airspeed_m_s"), ".1f", " m/s")),
        ("total energy", _fmt(energy * 1e-3 if energy is not None else None, ".1f", " kJ")),
        ("bank", _fmt(math.degrees(bank) if bank is not None else None, ".1f", "°")),
    ):
        vehicle.add_row(name, value)
    link = Table(title="link", show_header=False)
    contact = s.get("in_contact")
    link.add_row("in contact", "yes" if contact else "no" if contact is not None else "?")
    link.add_row("one-way latency", _fmt(s.get("one_way_latency_s"), ".1f", " s"))
    queues = s.get("queue_frames") or {}
    link.add_row("queue down / up", f"{queues.get('down', '—')} / {queues.get('up', '—')} frames")
    commands = Table(title="commands")
    for col in ("seq", "command", "state", "result", "sends"):
        commands.add_column(col)
    for rec in station.commands[-8:]:
        commands.add_row(str(rec.seq), rec.command_name, rec.state, rec.result_name or "", str(rec.sends))
    return Group(vehicle, link, commands)
