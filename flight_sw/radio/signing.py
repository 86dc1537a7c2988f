"""Uplink verification: MAVLink 2 signatures on what the ground sends.

Public surface
--------------
``PARAMS``
    ``RAD_SIGN_ALL`` (below).
``UPLINK_DROPPED``
    Event 0x0103.
:class:`UplinkSigning`
    ``accepts(msg, name)``: False (counted, reported) if a received frame must be dropped
    before anything handles it; ``state()`` / ``restore(state)``: the replay window's floors
    across restarts (``RadioLink.signing_state`` / ``restore_signing_state``, kept by
    :mod:`flight_sw.persist`).

With a signing key (``--signing-key``, :mod:`protocols.signing`) every uplink frame must
carry a valid MAVLink 2 signature that is not a replay (:class:`protocols.signing.UplinkVerifier`:
per (system, component, link id) a window of the newest accepted timestamps). ``RAD_SIGN_ALL``
= 0 relaxes this for everything but ``SAILPLANE_COMMAND``: unsigned interactive protocols
(COMMAND_LONG, parameters, missions: MAVSDK cannot sign) are then accepted, signed frames
are still checked; the launcher allows 0 only on an ``interactive`` link and sets 1 on
``dte`` and ``relay``. A frame that fails is dropped before anything handles it (a command
cannot burn a seq, a forged HEARTBEAT cannot keep the link "up"), counted in
``stats.uplink_unsigned`` / ``uplink_bad_signature`` / ``uplink_replayed`` (and
``stats.commands_unsigned`` for SAILPLANE_COMMANDs among them), reported as the
``UPLINK_DROPPED`` event (SAILPLANE_EVENT + STATUSTEXT: the first, then every 100th) and
sent down in SYS_STATUS (:mod:`flight_sw.radio.telemetry`). Without a key nothing is checked.
"""

from __future__ import annotations

from typing import Any

from flight_sw.events import EventDef, Severity
from flight_sw.params import Param
from flight_sw.radio.interface import RadioPort
from protocols.signing import UplinkVerifier, Verdict

__all__ = ["PARAMS", "UPLINK_DROPPED", "UplinkSigning"]

PARAMS = (
    Param("RAD_SIGN_ALL", 1, "", 0, 1,
          "With a signing key: 1 = every uplink frame needs a valid, fresh signature; 0 = only SAILPLANE_COMMAND "
          "(unsigned interactive protocols allowed, for MAVSDK; the launcher allows 0 on interactive links only).",
          integer=True),
)

UPLINK_DROPPED = EventDef(0x0103, "UPLINK_DROPPED", Severity.WARNING, "dropped {count} uplink frames: {reason}",
                          "Uplink frames failed the signature check (signing on) and were dropped: count so far "
                          "(all causes), reason of the latest (unsigned, bad signature, replayed). Reported for "
                          "the first, then every 100th; the counts by cause are in SYS_STATUS errors_count1..3.")


class UplinkSigning:
    """The signature check of every received frame (nothing checked without a key)."""

    def __init__(self, port: RadioPort, key: bytes | None) -> None:
        self._port = port
        self._verifier = UplinkVerifier(key) if key is not None else None

    def accepts(self, msg: Any, name: str) -> bool:
        """False (counted, reported) if the frame must be dropped.

        Signed frames are always checked (a bad or replayed one is dropped even where an
        unsigned one would do); unsigned ones pass only for ``RAD_SIGN_ALL`` = 0 and not for
        SAILPLANE_COMMAND.
        """
        if self._verifier is None:
            return True
        verdict = self._verifier.check(msg.get_msgbuf())
        if verdict is Verdict.OK:
            return True
        if verdict is Verdict.UNSIGNED and name != "SAILPLANE_COMMAND" and not self._sign_all():
            return True
        st = self._port.stats
        if verdict is Verdict.UNSIGNED:
            st.uplink_unsigned += 1
        elif verdict is Verdict.BAD_SIGNATURE:
            st.uplink_bad_signature += 1
        else:
            st.uplink_replayed += 1
        if name == "SAILPLANE_COMMAND" and verdict is not Verdict.REPLAYED:
            st.commands_unsigned += 1  # never queued: a forged frame must not burn a seq the station has not used yet
        n = st.uplink_unsigned + st.uplink_bad_signature + st.uplink_replayed
        if n == 1 or n % 100 == 0:
            self._port.report(UPLINK_DROPPED, count=n, reason=verdict.value)
        return False

    def state(self) -> dict[str, int] | None:
        """The replay window's floors to persist (None without a key)."""
        return self._verifier.export_state() if self._verifier is not None else None

    def restore(self, state: dict) -> None:
        """Resume: frames at or below the saved timestamps are replays (ValueError if malformed)."""
        if self._verifier is not None:
            self._verifier.restore_state(state)

    def _sign_all(self) -> bool:
        params = self._port.params
        return "RAD_SIGN_ALL" not in params or int(params["RAD_SIGN_ALL"]) != 0
