"""A minimal lockstep HIL client: answers each HIL_SENSOR once with fixed or scripted controls.

Not flight software (it estimates and controls nothing). It is the plant's own test and
benchmark peer: it shows what the transport and the plant cost without an autopilot, and
lets a test drive the plant over a real socket or serial line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from protocols.framing import pack
from protocols.link import Link, open_link
from protocols.mavlink import dialect

__all__ = ["ClientResult", "run_minimal_client"]

#: controls(time_usec) -> (roll, pitch, yaw) normalised commands
Script = Callable[[int], tuple[float, float, float]]


@dataclass
class ClientResult:
    steps: int
    first_stamp_us: int | None
    last_stamp_us: int | None
    duplicates: int
    out_of_order: int
    gps_frames: int
    sensor_frames: list


def run_minimal_client(address: str, steps: int, *, script: Script | None = None,
                       link: Link | None = None, keep_frames: bool = False,
                       idle_timeout_s: float = 30.0, spin_s: float = 0.001) -> ClientResult:
    """Connect to a lockstep plant and answer ``steps`` distinct HIL_SENSOR stamps.

    Each stamp is answered exactly once; a re-sent (duplicate) stamp is counted, not
    answered twice. ``idle_timeout_s`` only guards a test against a dead plant (I/O).
    """
    mod = dialect()
    own = link is None
    if link is None:
        link = open_link(address, listen=False, source_system=1, source_component=1)
    link.spin_s = spin_s
    mav = link.mav
    # Announce ourselves (over UDP this is how the plant learns where to send).
    link.send(mav.heartbeat_encode(mod.MAV_TYPE_FIXED_WING, mod.MAV_AUTOPILOT_GENERIC, 0, 0,
                                   mod.MAV_STATE_ACTIVE))
    controls = [0.0] * 16
    answered = 0
    last = None
    first = None
    duplicates = out_of_order = gps = 0
    frames = []
    id_sensor = mod.MAVLINK_MSG_ID_HIL_SENSOR
    id_gps = mod.MAVLINK_MSG_ID_HIL_GPS
    try:
        while answered < steps:
            msgs = link.recv(idle_timeout_s)
            if not msgs:
                if not link.connected():
                    break
                raise TimeoutError(f"no frame from the plant for {idle_timeout_s} s")
            out = b""
            for msg in msgs:
                mid = msg.get_msgId()
                if mid == id_gps:
                    gps += 1
                    continue
                if mid != id_sensor:
                    continue
                stamp = msg.time_usec
                if last is not None and stamp <= last:
                    if stamp == last:
                        duplicates += 1
                    else:
                        out_of_order += 1
                    continue
                if first is None:
                    first = stamp
                last = stamp
                if keep_frames:
                    frames.append(msg.get_msgbuf())
                if script is not None:
                    controls[0], controls[1], controls[2] = script(stamp)
                out += pack(mav, mav.hil_actuator_controls_encode(stamp, controls, 128, 1))
                answered += 1
                if answered >= steps:
                    break
            if out:
                link.send_bytes(out)
    finally:
        if own:
            link.close()
    return ClientResult(answered, first, last, duplicates, out_of_order, gps, frames)


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.minimal_client ADDRESS [--steps N]``: keep a lockstep plant stepping."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sitl.minimal_client", description=main.__doc__)
    parser.add_argument("address")
    parser.add_argument("--steps", type=int, default=10**9)
    args = parser.parse_args(argv)
    result = run_minimal_client(args.address, args.steps, idle_timeout_s=10.0, spin_s=0.0)
    print(result.steps)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
