"""Ground-facing MAVLink on the radio port, one module per service (as PX4's mavlink module).

Public surface
--------------
``PARAMS``
    Every radio parameter, in protocol index order: ``RAD_LOSS_S`` (link watch), the stream
    rates ``RAD_*_HZ`` (streams), ``RAD_EVT_N`` / ``RAD_EVT_HZ`` (events), ``RAD_SIGN_ALL``
    (signing). The downlink budget (``RAD_DL_*``) is :mod:`flight_sw.tlm_plan`'s, the
    ``CMDQ_*`` parameters :mod:`flight_sw.command_queue`'s, ``MIS_*`` :mod:`flight_sw.mission`'s.
``EVENTS``
    What the radio reports (block 0x01): command refusals (``CMD_REFUSED``, ``CMDQ_REFUSED``),
    uplink frames dropped (``UPLINK_DROPPED``), internal errors (``RADIO_ERROR``), link loss
    and return (``LINK_LOST``, ``LINK_UP``).
:class:`RadioLink`
    The endpoint (:mod:`flight_sw.radio.link`): ``poll(now_us)``, ``link_ok``, ``stats``,
    ``cmdq``, ``plan``, ``interval_us``, ``signing_state`` ... (see there).
:class:`Vehicle`, :class:`VehicleCalls`, :class:`RadioStats`
    The typed interfaces (:mod:`flight_sw.radio.interface`).
``STREAMS``, :class:`Stream`, ``MODES``, :class:`ModeInfo`
    The periodic messages, the modes as AVAILABLE_MODES gives them.

The services
------------
=====================  =================================================================
module                 service
=====================  =================================================================
``link``               :class:`RadioLink`: wiring, dispatch, the poll loop
``interface``          :class:`Vehicle`, :class:`RadioPort` (what a service is given),
                       :class:`Service` (what it declares), :class:`RadioStats`
``link_watch``         ground HEARTBEAT, link loss and return, PING
``signing``            uplink signature and replay check (a filter of the dispatch)
``commands``           COMMAND_LONG / COMMAND_INT, the one execution path of commands
``deep_space``         SAILPLANE_COMMAND, the command queue, statuses and their repetition
``params_service``     PARAM_REQUEST_LIST / READ / SET, DO_SET_PARAMETER
``mission_service``    the mission protocol (:class:`flight_sw.mission.MissionProtocol`)
``streams``            the periodic streams, the telemetry plan, message requests
``telemetry``          the telemetry messages built from the vehicle's snapshot
``standard_modes``     SAILPLANE_MODEs as MAVLink standard modes
``events_service``     SAILPLANE_EVENT + STATUSTEXT, their repetition, internal errors
=====================  =================================================================

Adding a service
----------------
A service is a :class:`~flight_sw.radio.interface.Service` subclass built with the
:class:`~flight_sw.radio.interface.RadioPort` (``RadioLink._port``): it sets ``handlers``
(MAVLink message name -> ``handler(msg)``; one service per name), optionally
``local_commands`` (MAV_CMD -> :class:`~flight_sw.radio.interface.LocalCommand`, answered
on the COMMAND_LONG/INT and SAILPLANE_COMMAND paths alike; integer parameters are checked by
the table in :mod:`flight_sw.radio.commands`) and ``periodic`` (its entries in the telemetry
plan, passed to :class:`~flight_sw.radio.streams.Streams`), and overrides ``poll(now_us)``.
It sends with ``port.send(msg)``, reports with ``port.report(EVENT, **args)`` (its
``EVENTS`` go into this package's ``EVENTS``, block 0x01, or a block of its own in
``flight_sw.app.EVENT_MODULES``), reads ``port.params`` (its ``PARAMS`` appended to this
package's ``PARAMS``, so no other index moves), counts in its own stats or in
:class:`RadioStats`, and is added to ``RadioLink._services`` where its timers belong in the
poll order. It never touches another service's state.
"""

from __future__ import annotations

from flight_sw.radio import events_service, link_watch, signing, streams
from flight_sw.radio.commands import CMD_REFUSED
from flight_sw.radio.deep_space import CMDQ_REFUSED
from flight_sw.radio.events_service import ERROR_TEXT_INTERVAL_US, RADIO_ERROR
from flight_sw.radio.interface import RadioPort, RadioStats, Service, Vehicle, VehicleCalls
from flight_sw.radio.link import RadioLink
from flight_sw.radio.link_watch import LINK_LOST, LINK_UP
from flight_sw.radio.params_service import PARAM_VALUES_PER_POLL
from flight_sw.radio.signing import UPLINK_DROPPED
from flight_sw.radio.standard_modes import MODES, ModeInfo
from flight_sw.radio.streams import MIN_INTERVAL_US, STREAMS, Stream
from flight_sw.radio.telemetry import CAPABILITIES, FLIGHT_SW_VERSION

__all__ = ["CAPABILITIES", "CMD_REFUSED", "CMDQ_REFUSED", "ERROR_TEXT_INTERVAL_US", "EVENTS", "FLIGHT_SW_VERSION",
           "LINK_LOST", "LINK_UP", "MIN_INTERVAL_US", "MODES", "PARAMS", "PARAM_VALUES_PER_POLL", "RADIO_ERROR",
           "STREAMS", "UPLINK_DROPPED", "ModeInfo", "RadioLink", "RadioPort", "RadioStats", "Service", "Stream",
           "Vehicle", "VehicleCalls"]

#: The radio's parameters in protocol index order (unchanged since radio.py was one module).
PARAMS = link_watch.PARAMS + streams.PARAMS + events_service.PARAMS + signing.PARAMS
EVENTS = (CMD_REFUSED, CMDQ_REFUSED, UPLINK_DROPPED, RADIO_ERROR, LINK_LOST, LINK_UP)
