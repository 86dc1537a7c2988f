<?xml version="1.0"?>
<!--
  Mars sailplane MAVLink dialect.

  Extends common.xml with the dynamic-soaring summary telemetry and commands.
  Ids were chosen in ranges no dialect shipped with pymavlink 2.4.50 uses:
  message 42500 (free between ardupilotmega's 42000-42001 and 50001+), commands
  31100-31101 (above MAV_CMD_USER_5 = 31014, below MAV_CMD_CAN_FORWARD = 32000).
  The Python bindings are generated from this file by protocols.mavlink.
-->
<mavlink>
  <include>common.xml</include>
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
  </messages>
</mavlink>
