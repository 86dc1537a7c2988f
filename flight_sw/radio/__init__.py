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
A service (e.g. file delivery over SAILPLANE_CFDP_PDU) is one module with a
:class:`~flight_sw.radio.interface.Service` subclass whose constructor takes the
:class:`~flight_sw.radio.interface.RadioPort` first:

- ``handlers``: MAVLink message name -> ``handler(msg)``, called for each message of that
  name addressed to us (signature already checked, at the poll's ``port.now_us``); one
  service per name (a second is refused at wiring);
- ``local_commands`` (optional): MAV_CMD -> :class:`~flight_sw.radio.interface.LocalCommand`,
  answered on the COMMAND_LONG/INT and SAILPLANE_COMMAND paths alike (integer parameters are
  checked by the table in :mod:`flight_sw.radio.commands`: add the command's row there);
- ``periodic`` (optional): its :class:`~flight_sw.radio.interface.Periodic` entries in the
  telemetry plan (a name in :data:`flight_sw.tlm_plan.PRIORITY` gives it a priority); it
  reads its grant with ``port.plan_interval_us(name)``;
- ``poll(now_us)``: its timers, called once per radio poll after every received message.

It sends with ``port.send(msg)`` (counted in ``stats.tx_by_type``), reports with
``port.report(EVENT, **args)`` (its ``EVENTS`` join this package's ``EVENTS`` if in block
0x01, else its module goes into ``flight_sw.app.EVENT_MODULES``), reads ``port.params``
(its module goes at the END of ``flight_sw.app.PARAM_MODULES`` so that no parameter index
moves: appending to this ``PARAMS`` would move the modules after the radio's), counts in its own stats, and never touches another service's
state. Plug it in with ``radio.add_service(lambda port: MyService(port, ...))`` (where the
flight software is wired, ``flight_sw.app``), or in ``RadioLink.__init__`` with the others:
its ``poll`` runs after the others' and before the events are drained, a raise in a handler
or ``poll`` is counted and reported (``RADIO_ERROR``), never raised out of ``poll``.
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
