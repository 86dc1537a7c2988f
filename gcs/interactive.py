"""The interactive path on MAVSDK (``mavsdk.asyncio``): missions, parameters, commands.

MAVSDK's request/response protocols have wall-clock timeouts of a few seconds: they work on
the ``interactive`` link profile only. Every function here first asks the
:class:`gcs.station.Station` (:meth:`~gcs.station.Station.require_interactive`) and raises
:class:`gcs.station.StationError` at once on a long-latency or out-of-contact link, instead
of hanging on MAVSDK's retries. Use the station's deep-space path
(:meth:`~gcs.station.Station.send_command`) there.

MAVSDK needs its own bridge endpoint: the bridge *sends* the downlink to its endpoints (as a
vehicle does), so MAVSDK listens (``udpin://127.0.0.1:PORT``) and PORT is given to the bridge
as ``--endpoint udp:127.0.0.1:PORT`` besides the station's own one.

    async with InteractiveClient(station, port) as client:
        await client.set_param("GD_LOIT_RAD", 2000.0)
        await client.upload_mission(items)
        ack = await client.send_command("SAILPLANE_SET_MODE", [2])

The module-level :func:`upload_mission`, :func:`set_param` and :func:`send_command` do the
same with a connection of their own.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
from typing import Any, Iterable, Sequence

from gcs.station import Station, StationError, resolve_command

__all__ = ["InteractiveClient", "free_udp_port", "send_command", "set_param", "upload_mission"]

#: Wall-clock bound of one MAVSDK request (the link is interactive when these run).
REQUEST_WALL_S = 30.0
DISCOVERY_WALL_S = 30.0


def free_udp_port() -> int:
    """A loopback UDP port the OS just reported free (for MAVSDK's bridge endpoint)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class InteractiveClient:
    """A MAVSDK ground station listening on ``udpin://127.0.0.1:port`` (a bridge endpoint)."""

    def __init__(self, station: Station, port: int, *, request_wall_s: float = REQUEST_WALL_S) -> None:
        self.station = station
        self.port = int(port)
        self.request_wall_s = request_wall_s
        self._mavsdk: Any = None
        self.system: Any = None

    async def __aenter__(self) -> InteractiveClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> Any:
        """Start MAVSDK and wait for the vehicle (refused up front on a non-interactive link)."""
        self.station.require_interactive("MAVSDK connection")
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        await self._mavsdk.__aenter__()
        await self._mavsdk.add_any_connection(f"udpin://127.0.0.1:{self.port}")
        self.system = await self._mavsdk.first_autopilot(timeout_s=DISCOVERY_WALL_S)
        if self.system is None:
            await self.close()
            raise StationError(f"MAVSDK saw no vehicle on udpin://127.0.0.1:{self.port} within "
                               f"{DISCOVERY_WALL_S:g} s: is that port one of the bridge's endpoints?")
        return self.system

    async def close(self) -> None:
        if self._mavsdk is not None:
            m, self._mavsdk = self._mavsdk, None
            await m.__aexit__(None, None, None)

    async def _bounded(self, what: str, coro: Any) -> Any:
        self.station.require_interactive(what)
        if self.system is None:
            raise StationError(f"{what}: not connected (use 'async with InteractiveClient(...)')")
        try:
            return await asyncio.wait_for(coro, self.request_wall_s)
        except asyncio.TimeoutError:
            raise StationError(f"{what}: no answer within {self.request_wall_s:g} s of wall time") from None

    async def set_param(self, name: str, value: float) -> float:
        """Set a parameter (float or, for an int value, int) and read it back."""
        from mavsdk.asyncio.plugins.param import ParamAsync

        self.station.require_interactive(f"set_param {name}")
        param = ParamAsync(self.system)
        if isinstance(value, int) and not isinstance(value, bool):
            await self._bounded(f"set_param {name}", param.set_param_int(name, value))
            return float(await self._bounded(f"get_param {name}", param.get_param_int(name)))
        await self._bounded(f"set_param {name}", param.set_param_float(name, float(value)))
        return float(await self._bounded(f"get_param {name}", param.get_param_float(name)))

    async def upload_mission(self, items: Sequence[Any]) -> list[Any]:
        """Upload raw mission items (``mavsdk.plugins.mission_raw.MissionItem``), return the download."""
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

        self.station.require_interactive("mission upload")
        mission = MissionRawAsync(self.system)
        await self._bounded("mission upload", mission.upload_mission(list(items)))
        return list(await self._bounded("mission download", mission.download_mission()))

    async def send_command(self, command: int | str, params: Iterable[float] = ()) -> dict:
        """COMMAND_LONG to the vehicle; returns the final COMMAND_ACK's fields (``result`` = MAV_RESULT)."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage

        cmd = resolve_command(command)
        what = f"command {command}"
        self.station.require_interactive(what)
        p = [float(x) for x in params] + [0.0] * 7
        if any(not math.isfinite(x) for x in p[:7]):
            raise StationError(f"{what}: parameters must be finite for JSON, got {p[:7]}")
        fields = {"target_system": 1, "target_component": 1, "command": cmd, "confirmation": 0,
                  **{f"param{i + 1}": p[i] for i in range(7)}}
        direct = MavlinkDirectAsync(self.system)
        msg = MavlinkMessage(message_name="COMMAND_LONG", system_id=255, component_id=190,
                             target_system_id=1, target_component_id=1, fields_json=json.dumps(fields))
        ack = await self._bounded(what, direct.send_command(msg))
        try:
            return json.loads(ack.fields_json) if ack is not None and ack.fields_json else {}
        except ValueError:
            return {}


async def upload_mission(station: Station, port: int, items: Sequence[Any]) -> list[Any]:
    """Connect, upload ``items``, return what the vehicle gives back; StationError unless interactive."""
    station.require_interactive("mission upload")
    async with InteractiveClient(station, port) as c:
        return await c.upload_mission(items)


async def set_param(station: Station, port: int, name: str, value: float) -> float:
    """Connect, set a parameter, return the value read back; StationError unless interactive."""
    station.require_interactive(f"set_param {name}")
    async with InteractiveClient(station, port) as c:
        return await c.set_param(name, value)


async def send_command(station: Station, port: int, command: int | str, params: Iterable[float] = ()) -> dict:
    """Connect, send a COMMAND_LONG, return its ack fields; StationError unless interactive."""
    station.require_interactive(f"command {command}")
    async with InteractiveClient(station, port) as c:
        return await c.send_command(command, params)
