"""The operator console: what the station knows, as a line or as a live (rich) panel.

Shows mode, altitude, airspeed, total energy, bank, the link (in contact, one-way latency,
queues), the deep-space command statuses and (in the panel) the latest flight-software
events, each from the station's own telemetry (:class:`gcs.ground.GroundState`), never
from ground truth. A value older than ``stale_after_s`` of sim time is marked with its age
(``alt 1810 m (92 s old)``): after a blackout, or a dead bridge, the console shows that nothing new has arrived instead of
repeating the last values as if they were current. :func:`header` says where ground
stations connect; ``sim_speed`` (sim seconds per wall second, measured by the caller) is
shown when given.
"""

from __future__ import annotations

import math
from typing import Any

from gcs.ground import GroundState, Reading

__all__ = ["STALE_AFTER_S", "header", "line", "panel"]

#: Sim seconds after which a value is shown as stale, with its age. Telemetry streams at
#: 1-10 Hz on the interactive link; 5 s is several missed reports, not jitter.
STALE_AFTER_S = 5.0


def _fmt(r: Reading[Any] | None, now_s: float, spec: str, unit: str = "", *, scale: float = 1.0,
         stale_after_s: float = STALE_AFTER_S) -> str:
    value = None if r is None else r.value
    if value is None or isinstance(value, bool) or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    text = f"{value * scale:{spec}}{unit}"
    return text + _age(r, now_s, stale_after_s)


def _age(r: Reading[Any] | None, now_s: float, stale_after_s: float) -> str:
    if r is None:
        return ""
    age = r.age_s(now_s)
    return f" ({age:.0f} s old)" if age > stale_after_s else ""


def _contact(s: GroundState, stale_after_s: float) -> str:
    r = s.in_contact
    word = "?" if r is None else "up" if r.value else "down"
    return word + _age(r, s.sim_time_s, stale_after_s)


def _mode(s: GroundState, stale_after_s: float) -> str:
    return (s.mode.value if s.mode is not None else "?") + _age(s.mode, s.sim_time_s, stale_after_s)


def header(station: Any) -> str:
    """Where ground stations (QGroundControl, MAVProxy, MAVSDK) connect, from the station's bridge."""
    own = f"udp:127.0.0.1:{getattr(station, 'port', '')}"
    others = [e for e in getattr(station, "bridge_endpoints", []) or [] if e != own]
    if not others:
        return "ground stations: no bridge endpoint besides this console's"
    return ("ground stations: listen on " + ", ".join(others)
            + " (the bridge sends MAVLink 2 there and forwards the replies to the vehicle)")


def line(station: Any, *, sim_speed: float | None = None, stale_after_s: float = STALE_AFTER_S) -> str:
    """One console line (headless mode); ``sim_speed``: sim seconds per wall second, if measured."""
    s: GroundState = station.state()
    now = s.sim_time_s
    pending = [c for c in station.commands if not c.done]
    # sim s per wall s, fixed width so that the columns stay aligned
    speed = f"  x{sim_speed:5.1f}" if sim_speed is not None and math.isfinite(sim_speed) else " " * 8
    return (f"t={now:8.1f} s{speed}  {_mode(s, stale_after_s):7s}  "
            f"alt {_fmt(s.altitude_m, now, '7.0f', ' m', stale_after_s=stale_after_s)}  "
            f"Va {_fmt(s.airspeed_m_s, now, '5.1f', ' m/s', stale_after_s=stale_after_s)}  "
            f"E {_fmt(s.total_energy_j, now, '6.1f', ' kJ', scale=1e-3, stale_after_s=stale_after_s)}  "
            f"bank {_fmt(s.bank_deg, now, '5.1f', '°', stale_after_s=stale_after_s)}  "
            f"link {_contact(s, stale_after_s)} "
            f"{_fmt(s.one_way_latency_s, now, '.1f', ' s', stale_after_s=stale_after_s)}  "
            f"commands {len(station.commands) - len(pending)} done / {len(pending)} open")


def panel(station: Any, *, sim_speed: float | None = None, stale_after_s: float = STALE_AFTER_S):
    """A rich renderable: vehicle, link and command tables."""
    from rich.console import Group
    from rich.table import Table

    s: GroundState = station.state()
    now = s.sim_time_s
    speed = f", x{sim_speed:.1f} sim s per wall s" if sim_speed is not None and math.isfinite(sim_speed) else ""
    vehicle = Table(title=f"vehicle  (sim {now:.1f} s{speed})", show_header=False)
    for name, value in (
        ("mode", _mode(s, stale_after_s)),
        ("altitude", _fmt(s.altitude_m, now, ".0f", " m", stale_after_s=stale_after_s)),
        ("airspeed", _fmt(s.airspeed_m_s, now, ".1f", " m/s", stale_after_s=stale_after_s)),
        ("total energy", _fmt(s.total_energy_j, now, ".1f", " kJ", scale=1e-3, stale_after_s=stale_after_s)),
        ("bank", _fmt(s.bank_deg, now, ".1f", "°", stale_after_s=stale_after_s)),
    ):
        vehicle.add_row(name, value)
    link = Table(title="link", show_header=False)
    link.add_row("in contact", _contact(s, stale_after_s))
    link.add_row("one-way latency", _fmt(s.one_way_latency_s, now, ".1f", " s", stale_after_s=stale_after_s))
    link.add_row("queue down / up", f"{_fmt(s.down_queue_frames, now, 'd')} / {_fmt(s.up_queue_frames, now, 'd')} "
                                    f"frames")
    link.add_row("ground stations", header(station).removeprefix("ground stations: "))
    commands = Table(title="commands")
    for col in ("seq", "command", "state", "result", "sends"):
        commands.add_column(col)
    for rec in station.commands[-8:]:
        commands.add_row(str(rec.seq), rec.command_name, rec.state, rec.result_name or "", str(rec.sends))
    events = Table(title="events (vehicle time)")
    for col in ("t s", "severity", "event", "text"):
        events.add_column(col)
    for ev in list(getattr(station, "events", []))[-6:]:
        events.add_row(f"{ev.time_us * 1e-6:.1f}", ev.severity, ev.name, ev.text)
    return Group(vehicle, link, commands, events)
