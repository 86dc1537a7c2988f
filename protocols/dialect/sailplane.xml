<?xml version="1.0"?>
<!--
  Mars sailplane MAVLink dialect.

  Extends development.xml (which includes common.xml) with the dynamic-soaring summary
  telemetry and commands. development.xml brings the standard-modes messages
  AVAILABLE_MODES (435) and CURRENT_MODE (436), which pymavlink 2.4.50 does not have in
  common.xml; a ground station learns our mode names from them.
  Ids were chosen in ranges no dialect shipped with pymavlink 2.4.50 uses:
  messages 42500-42505 (free between ardupilotmega's 42000-42001 and 50001+; the
  MAV_CMD values 42501-42505 of ardupilotmega are commands, another id space),
  commands 31100-31102 (above MAV_CMD_USER_5 = 31014, below MAV_CMD_CAN_FORWARD = 32000).
  The deep-space command path: SAILPLANE_COMMAND (42501) up, SAILPLANE_COMMAND_STATUS
  (42502) down; sim time throughout; seqs per sender, the status names the sender
  (flight_sw/command_queue.py); signed when the vehicle has a key (protocols/signing.py).
  SAILPLANE_EVENT (42503) down: one occurrence of a declared flight-software event; the ids
  are decoded with the catalogue protocols/dialect/events.json (protocols.events).
  SAILPLANE_CFDP_PDU (42504) both ways: one CCSDS File Delivery Protocol PDU
  (protocols/file_delivery.py); SAILPLANE_RECORD_STATUS (42505) down: the on-board record
  store the files come from (flight_sw/record_store.py).
  The Python bindings are generated from this file by protocols.mavlink.
-->
<mavlink>
  <include>development.xml</include>
  <version>1</version>
  <enums>
    <enum name="SAILPLANE_MODE">
      <description>Flight mode of the sailplane's flight software. Reported in SOARING_STATUS.mode and HEARTBEAT.custom_mode; set with MAV_CMD_SAILPLANE_SET_MODE (or MAV_CMD_DO_SET_MODE with base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and custom_mode = SAILPLANE_MODE).</description>
      <entry value="0" name="SAILPLANE_MODE_DEPLOY">
        <description>Aeroshell separation and inflation; surfaces held, no guidance.</description>
      </entry>
      <entry value="1" name="SAILPLANE_MODE_GLIDE">
        <description>Wings-level glide on a commanded heading at best glide speed.</description>
      </entry>
      <entry value="2" name="SAILPLANE_MODE_LOITER">
        <description>Circle a point at constant radius.</description>
      </entry>
      <entry value="3" name="SAILPLANE_MODE_MISSION">
        <description>Follow the uploaded mission items.</description>
      </entry>
      <entry value="4" name="SAILPLANE_MODE_SOAR">
        <description>Track planned dynamic-soaring cycles in the wind gradient.</description>
      </entry>
      <entry value="5" name="SAILPLANE_MODE_SAFE">
        <description>Failsafe: conservative glide, stall and load margins maximal, commands other than mode changes refused.</description>
      </entry>
    </enum>
    <enum name="SAILPLANE_TIME_REFERENCE">
      <description>Time base of SAILPLANE_COMMAND.execute_at_usec. All times are simulation time (the plant's time base, us), never a wall clock.</description>
      <entry value="0" name="SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME">
        <description>execute_at_usec is an absolute simulation time; 0 means on receipt.</description>
      </entry>
      <entry value="1" name="SAILPLANE_TIME_REFERENCE_RELATIVE_TO_RECEIPT">
        <description>execute_at_usec is a delay after the vehicle received the command; 0 means on receipt.</description>
      </entry>
    </enum>
    <enum name="SAILPLANE_COMMAND_STATE">
      <description>Onboard state of a deep-space command (SAILPLANE_COMMAND), reported in SAILPLANE_COMMAND_STATUS.</description>
      <entry value="0" name="SAILPLANE_COMMAND_STATE_UNKNOWN">
        <description>Never sent: the vehicle has no record of this seq.</description>
      </entry>
      <entry value="1" name="SAILPLANE_COMMAND_STATE_RECEIVED">
        <description>Accepted onboard and queued until execute_at_usec (time-tagged) or the next cycle (on receipt).</description>
      </entry>
      <entry value="2" name="SAILPLANE_COMMAND_STATE_EXECUTED">
        <description>Executed once; result is the vehicle's MAV_RESULT (ACCEPTED, or IN_PROGRESS until a later status gives the final result).</description>
      </entry>
      <entry value="3" name="SAILPLANE_COMMAND_STATE_REFUSED">
        <description>Not executed, or executed and refused by the vehicle: result (MAV_RESULT) and reason (SAILPLANE_COMMAND_REASON) say why.</description>
      </entry>
      <entry value="4" name="SAILPLANE_COMMAND_STATE_EXPIRED">
        <description>Not executed: its execution time was further in the past than the tolerance (CMDQ_LATE_S) when it was received or came due.</description>
      </entry>
      <entry value="5" name="SAILPLANE_COMMAND_STATE_REJECTED_STALE">
        <description>Not executed: seq is at or below the highest seq of the same sender forgotten from the onboard history window, so the vehicle cannot tell whether it ran already (at-most-once wins).</description>
      </entry>
    </enum>
    <enum name="SAILPLANE_COMMAND_REASON">
      <description>Why a deep-space command ended in a state other than EXECUTED with MAV_RESULT_ACCEPTED.</description>
      <entry value="0" name="SAILPLANE_COMMAND_REASON_NONE">
        <description>No problem.</description>
      </entry>
      <entry value="1" name="SAILPLANE_COMMAND_REASON_VEHICLE">
        <description>The vehicle answered the command with this result (as it would a COMMAND_LONG), e.g. MAV_RESULT_UNSUPPORTED for an unknown command.</description>
      </entry>
      <entry value="2" name="SAILPLANE_COMMAND_REASON_QUEUE_FULL">
        <description>CMDQ_SIZE time-tagged commands were already waiting.</description>
      </entry>
      <entry value="3" name="SAILPLANE_COMMAND_REASON_LATE">
        <description>Execution time more than CMDQ_LATE_S in the past.</description>
      </entry>
      <entry value="4" name="SAILPLANE_COMMAND_REASON_TOO_FAR_AHEAD">
        <description>Execution time more than CMDQ_HORIZON_S in the future.</description>
      </entry>
      <entry value="5" name="SAILPLANE_COMMAND_REASON_BAD_TIME_REFERENCE">
        <description>time_reference is not a SAILPLANE_TIME_REFERENCE.</description>
      </entry>
      <entry value="6" name="SAILPLANE_COMMAND_REASON_STALE_SEQ">
        <description>seq at or below the highest seq of this sender forgotten from the onboard history window.</description>
      </entry>
      <entry value="7" name="SAILPLANE_COMMAND_REASON_INTERNAL_ERROR">
        <description>Executing the command raised inside the flight software (result MAV_RESULT_FAILED).</description>
      </entry>
      <entry value="8" name="SAILPLANE_COMMAND_REASON_SEQ_AHEAD">
        <description>seq more than CMDQ_SEQ_AHEAD above the highest seq the vehicle has stored from this sender; nothing is kept (send it again under a seq in the window).</description>
      </entry>
    </enum>
    <enum name="MAV_CMD">
      <entry value="31100" name="MAV_CMD_SAILPLANE_DYNAMIC_SOARING" hasLocation="false" isDestination="false">
        <description>Start or stop dynamic soaring. On start the vehicle enters SAILPLANE_MODE_SOAR once the estimated wind gradient exceeds param2 and plans cycles inside the altitude band.</description>
        <param index="1" label="Enable" minValue="0" maxValue="1" increment="1">0: stop (return to previous mode), 1: start.</param>
        <param index="2" label="Min Gradient" units="1/s" minValue="0">Minimum estimated vertical wind gradient dW/dh to engage.</param>
        <param index="3" label="Alt Lower" units="m">Lower bound of the allowed altitude band (above areoid).</param>
        <param index="4" label="Alt Upper" units="m">Upper bound of the allowed altitude band (above areoid).</param>
        <param index="5" label="Heading" units="deg" minValue="0" maxValue="360">Preferred mean heading of the cycles, NaN for no preference.</param>
        <param index="6" label="Imaging" minValue="0" maxValue="1" increment="1">1: constrain cycles so the camera can image (limited bank during exposures), 0: no constraint.</param>
        <param index="7" reserved="true" default="0"/>
      </entry>
      <entry value="31101" name="MAV_CMD_SAILPLANE_SET_MODE" hasLocation="false" isDestination="false">
        <description>Set the sailplane flight mode.</description>
        <param index="1" label="Mode" enum="SAILPLANE_MODE">Requested mode.</param>
        <param index="2" reserved="true" default="0"/>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
      <entry value="31102" name="MAV_CMD_SAILPLANE_RECORD_CLOSE" hasLocation="false" isDestination="false">
        <description>Close the on-board record segment being written now and send it down by file delivery (SAILPLANE_CFDP_PDU), instead of at its REC_SEG_S / REC_SEG_N limit: the ground asks for everything recorded so far. Accepted with nothing open too (nothing to send).</description>
        <param index="1" reserved="true" default="0"/>
        <param index="2" reserved="true" default="0"/>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="42500" name="SOARING_STATUS">
      <description>Dynamic-soaring summary: energy state, wind-gradient estimate and cycle tracking. Small enough for the deep-space telemetry summary.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time (plant's time base).</field>
      <field type="uint8_t" name="mode" enum="SAILPLANE_MODE">Current flight mode.</field>
      <field type="float" name="total_energy" units="J">Total mechanical energy of the vehicle, m*(g*h + Va^2/2) with Mars g.</field>
      <field type="float" name="energy_rate" units="W">Rate of change of total energy.</field>
      <field type="float" name="wind_gradient" units="1/s">Estimated vertical gradient of horizontal wind dW/dh.</field>
      <field type="float" name="wind_gradient_sigma" units="1/s">One-sigma uncertainty of wind_gradient.</field>
      <field type="uint32_t" name="cycle_index">Index of the current soaring cycle (0 before the first).</field>
      <field type="float" name="cycle_phase">Phase within the current cycle, 0..1.</field>
      <field type="float" name="planned_gain" units="J">Energy gain per cycle predicted by the planner.</field>
      <field type="float" name="measured_gain" units="J">Energy gained over the last completed cycle.</field>
    </message>
    <message id="42501" name="SAILPLANE_COMMAND">
      <description>Deep-space command (ground to vehicle): a MAV_CMD with its seven COMMAND_LONG parameters, a station sequence number and an optional time tag. Executed at most once per seq, however often the uplink repeats it; acknowledged only in telemetry (SAILPLANE_COMMAND_STATUS, HIGH_LATENCY2), never by COMMAND_ACK, so that nothing waits for a reply across the light time.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID (0: any).</field>
      <field type="uint32_t" name="seq">The station's command sequence number: unique per command from this sender (the frame's source system and component), increasing; the uplink may repeat a command with the same seq.</field>
      <field type="uint64_t" name="execute_at_usec" units="us">When to execute, in simulation time, interpreted by time_reference; 0: on receipt.</field>
      <field type="uint8_t" name="time_reference" enum="SAILPLANE_TIME_REFERENCE">Time base of execute_at_usec.</field>
      <field type="uint16_t" name="command" enum="MAV_CMD">Command to execute, as in COMMAND_LONG.</field>
      <field type="float" name="param1">Parameter 1, as in COMMAND_LONG.</field>
      <field type="float" name="param2">Parameter 2, as in COMMAND_LONG.</field>
      <field type="float" name="param3">Parameter 3, as in COMMAND_LONG.</field>
      <field type="float" name="param4">Parameter 4, as in COMMAND_LONG.</field>
      <field type="float" name="param5">Parameter 5, as in COMMAND_LONG.</field>
      <field type="float" name="param6">Parameter 6, as in COMMAND_LONG.</field>
      <field type="float" name="param7">Parameter 7, as in COMMAND_LONG.</field>
    </message>
    <message id="42502" name="SAILPLANE_COMMAND_STATUS">
      <description>Onboard state of one deep-space command (vehicle to ground). Sent on every state change and when a command is received again, then repeated (the most recent CMDQ_STAT_N statuses in turn at CMDQ_STAT_HZ of simulation time) so that a status lost on the link arrives later.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time at which this state was entered.</field>
      <field type="uint32_t" name="seq">Sequence number of the command (SAILPLANE_COMMAND.seq).</field>
      <field type="uint16_t" name="command" enum="MAV_CMD">The command of that seq.</field>
      <field type="uint8_t" name="state" enum="SAILPLANE_COMMAND_STATE">State of the command.</field>
      <field type="uint8_t" name="result" enum="MAV_RESULT">Result of execution (EXECUTED, REFUSED by the vehicle), or why it was not queued: MAV_RESULT_TEMPORARILY_REJECTED (queue full), MAV_RESULT_DENIED (late, too far ahead, bad time reference, stale); MAV_RESULT_ACCEPTED while RECEIVED.</field>
      <field type="uint8_t" name="reason" enum="SAILPLANE_COMMAND_REASON">Why it is not EXECUTED/ACCEPTED.</field>
      <field type="uint64_t" name="execute_at_usec" units="us">Absolute simulation time the command is or was scheduled for (receipt time for untagged commands).</field>
      <field type="uint32_t" name="last_executed_seq" invalid="UINT32_MAX">seq of the command most recently executed onboard (any command), UINT32_MAX if none yet.</field>
      <field type="uint16_t" name="pending">Number of time-tagged commands waiting onboard.</field>
      <extensions/>
      <field type="uint8_t" name="target_system">System ID of the sender of the command (its SAILPLANE_COMMAND frame's source): seqs are per sender. 0: not known.</field>
      <field type="uint8_t" name="target_component">Component ID of the sender of the command.</field>
    </message>
    <message id="42503" name="SAILPLANE_EVENT">
      <description>One occurrence of a declared flight-software event (vehicle to ground), sent at once when it happens, followed by a STATUSTEXT rendered from the event's format. The id names the event in the catalogue generated from the flight software's declarations (protocols/dialect/events.json, read by protocols.events: id -> name, severity, format); the high byte is the reporting module's block (0x01 radio and commands, 0x02 modes, 0x03 estimator and sensor health, 0x04 mission, 0x05 soaring, 0x06 parameters, 0x07 application). A gap in sequence tells the ground how many occurrences the link lost.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Simulation time of the occurrence: the HIL stamp (us) / 1000.</field>
      <field type="uint16_t" name="event_id">Event id (catalogue).</field>
      <field type="uint16_t" name="sequence">Occurrence counter of the vehicle's event log (wraps at 65536).</field>
      <field type="uint8_t" name="severity" enum="MAV_SEVERITY">Severity declared for the event.</field>
      <field type="char[40]" name="args">The occurrence's arguments as compact JSON (an object), shortened to fit: long strings are cut and arguments that still do not fit are left out ("~": n arguments left out); always valid JSON.</field>
    </message>
    <message id="42504" name="SAILPLANE_CFDP_PDU">
      <description>One CCSDS File Delivery Protocol PDU (CCSDS 727.0-B-5; class 2, acknowledged with deferred NAK), either direction: file data, Metadata, EOF and Prompt from the file sender, ACK, NAK and Finished from the receiver. The PDU is carried whole (header included, with its CRC-16), never split across frames: the sender limits PDUs to 252 bytes. Not FILE_TRANSFER_PROTOCOL, whose payload means MAVLink FTP to MAVSDK, MAVProxy and QGroundControl (protocols/file_delivery.py).</description>
      <field type="uint8_t" name="target_system">System ID of the receiving CFDP entity's system (0: broadcast).</field>
      <field type="uint8_t" name="target_component">Component ID (0: any).</field>
      <field type="uint8_t" name="length" units="bytes">Number of valid bytes in data (1..252).</field>
      <field type="uint8_t[252]" name="data">The PDU, length bytes; the rest zero (MAVLink 2 truncates trailing zeros on the wire).</field>
    </message>
    <message id="42505" name="SAILPLANE_RECORD_STATUS">
      <description>The on-board record store (vehicle to ground): every telemetry record and event the vehicle numbers and keeps until the ground has confirmed it by file delivery (SAILPLANE_CFDP_PDU). Sent with every telemetry record (REC_PERIOD_S). Record numbers start at 0 and are never reused; a record is in exactly one segment file.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time.</field>
      <field type="uint32_t" name="next_record">Records numbered so far: the number the next record will get.</field>
      <field type="uint32_t" name="closed_records">Records in closed segments (offered to file delivery), delivered or not.</field>
      <field type="uint32_t" name="confirmed_records">Records in segments the ground confirmed (CFDP Finished, complete), deleted on board.</field>
      <field type="uint32_t" name="dropped_records">Records deleted unconfirmed to make room (REC_CAP_B), or refused with no room: lost on board.</field>
      <field type="uint32_t" name="store_bytes" units="bytes">Bytes the store holds.</field>
      <field type="uint16_t" name="segments_pending">Closed segments not yet confirmed.</field>
    </message>
  </messages>
</mavlink>
