<?xml version="1.0"?>
<!--
  MAVLink dialect of the formation SITL: common.xml plus the messages and commands of the
  event-triggered cooperative path-following controller. development.xml is included (it
  includes common.xml) for the standard modes microservice: AVAILABLE_MODES, CURRENT_MODE,
  AVAILABLE_MODES_MONITOR and MAV_MODE_PROPERTY (not in pymavlink 2.4.50's common.xml).

  Regenerate the Python module after every edit:   python scripts/gen_dialect.py
  (tests/test_dialect.py fails when formation_dialect.py does not match this file).
  Human-readable reference: docs/protocol.md.

  Frames. Unless a field says otherwise, positions and velocities are in the WORLD frame of
  the motion-capture hall: x east, y north, z up (ENU-like, right-handed), origin at the hall
  origin, heading/course angles counter-clockwise from +x (east). Standard MAVLink messages
  (LOCAL_POSITION_NED, ATTITUDE, ...) keep their NED meaning: north = world y, east = world x,
  down = -world z, yaw_ned = wrap(pi/2 - heading_world).

  Ids. Messages 52500-52504 and MAV_CMD 42800-42801 are unused by every dialect shipped with
  pymavlink 2.4.50 (common.xml, ardupilotmega.xml and all.xml; csAirLink uses 52000-52001).
-->
<mavlink>
  <include>development.xml</include>
  <version>3</version>
  <enums>
    <enum name="FORMATION_SIGNING_FLAGS" bitmask="true">
      <description>State bits of FORMATION_SIGNING_STATUS.</description>
      <entry value="1" name="FORMATION_SIGNING_FLAGS_ON">
        <description>A key is set: the FC signs what it sends and accepts only packets signed with that key.</description>
      </entry>
      <entry value="2" name="FORMATION_SIGNING_FLAGS_STORAGE_ERROR">
        <description>The stored signing record could not be read; the FC accepts nothing unsigned but SETUP_SIGNING until a key is installed.</description>
      </entry>
    </enum>
    <enum name="FORMATION_ELLIPSE_FLAGS" bitmask="true">
      <description>Quality and origin of a published FORMATION_ELLIPSE.</description>
      <entry value="1" name="FORMATION_ELLIPSE_FLAGS_FIT_VALID">
        <description>The ellipse is a valid fit of the leader's recent motion-capture track (residual and arc coverage within the GCS limits).</description>
      </entry>
      <entry value="2" name="FORMATION_ELLIPSE_FLAGS_FROM_MISSION">
        <description>No good fit yet (or the fit was rejected): the published ellipse is the mission's MAV_CMD_NAV_FORMATION_ORBIT ellipse. fit_rms is NaN.</description>
      </entry>
      <entry value="4" name="FORMATION_ELLIPSE_FLAGS_SHORT_ARC_RULE_ACTIVE">
        <description>The leader's track covers too short an arc for a free five-parameter fit; the published ellipse is constrained by the GCS's short-arc rule (e.g. axes held at the mission values, centre and rotation fitted).</description>
      </entry>
      <entry value="8" name="FORMATION_ELLIPSE_FLAGS_MOCAP_STALE">
        <description>The leader has not been seen by the motion-capture system within the GCS's staleness limit; the last ellipse is being repeated.</description>
      </entry>
    </enum>
    <enum name="FORMATION_PREDICTOR">
      <description>Dead-reckoning model a receiver applies to a FORMATION_NEIGHBOUR_STATE between two broadcasts (docs/control.md, neighbour prediction and event trigger). Values equal the FC parameter ETM_PRED.</description>
      <entry value="0" name="FORMATION_PREDICTOR_STRAIGHT">
        <description>Straight line: x_hat(t) = x_k + (t - t_k) v_k (the paper).</description>
      </entry>
      <entry value="1" name="FORMATION_PREDICTOR_CONSTANT_TURN">
        <description>Constant turn: the ground velocity v_k rotates at turn_rate (rad/s, CCW positive) from t_k; reduces to STRAIGHT when turn_rate is 0.</description>
      </entry>
    </enum>
    <enum name="FORMATION_ESTIMATOR_HEALTH" bitmask="true">
      <description>Health of the FC's state estimator, reported in FORMATION_STATUS.</description>
      <entry value="1" name="FORMATION_ESTIMATOR_HEALTH_VISION_OK">
        <description>External vision / motion-capture fixes (VISION_POSITION_ESTIMATE or ODOMETRY) are arriving and fused.</description>
      </entry>
      <entry value="2" name="FORMATION_ESTIMATOR_HEALTH_FLOW_OK">
        <description>Optical flow is healthy and fused.</description>
      </entry>
      <entry value="4" name="FORMATION_ESTIMATOR_HEALTH_IMU_OK">
        <description>The IMU is healthy.</description>
      </entry>
      <entry value="8" name="FORMATION_ESTIMATOR_HEALTH_DIVERGED">
        <description>The position estimate has diverged or is unbounded (no absolute fix for too long); the controller must not trust it.</description>
      </entry>
    </enum>
    <enum name="FORMATION_STATE">
      <description>State of the formation controller on one FC.</description>
      <entry value="0" name="FORMATION_STATE_IDLE">
        <description>The formation controller is not running.</description>
      </entry>
      <entry value="1" name="FORMATION_STATE_JOINING">
        <description>Flying towards the own lane and arc slot; errors still large.</description>
      </entry>
      <entry value="2" name="FORMATION_STATE_IN_FORMATION">
        <description>Path and arc errors within the FC's in-formation thresholds.</description>
      </entry>
      <entry value="3" name="FORMATION_STATE_FAILSAFE">
        <description>A failsafe (lost ellipse, estimator diverged, lost link) is active; the FORMATION_FAILSAFE_ACTION of the slot item applies.</description>
      </entry>
    </enum>
    <enum name="FORMATION_LINK_DIRECTION">
      <description>Direction of an emulated vehicle radio link (the ESP32 Wi-Fi bridge), reported in FORMATION_LINK_STATS.</description>
      <entry value="0" name="FORMATION_LINK_DIRECTION_TO_VEHICLE">
        <description>From the network (GCS, other vehicles) through the bridge to the FC.</description>
      </entry>
      <entry value="1" name="FORMATION_LINK_DIRECTION_FROM_VEHICLE">
        <description>From the FC through the bridge to the network.</description>
      </entry>
    </enum>
    <enum name="FORMATION_FAILSAFE_ACTION">
      <description>What an FC does when a failsafe triggers (FC parameter FS_ACTION, or param4 of MAV_CMD_DO_FORMATION_SLOT for one flight). A failsafe is not a mode: it switches the flight mode (HOLD or LAND), announces the cause in a STATUSTEXT (severity CRITICAL) and sets HEARTBEAT.system_status to MAV_STATE_CRITICAL while in effect.</description>
      <entry value="0" name="FORMATION_FAILSAFE_ACTION_CONTINUE">
        <description>Keep the mode (e.g. follow the last known ellipse with the last known neighbour predictions) until the cause clears; a navigation fault lands instead.</description>
      </entry>
      <entry value="1" name="FORMATION_FAILSAFE_ACTION_HOLD">
        <description>Switch to FORMATION_CUSTOM_MODE_HOLD: stop and hover in place.</description>
      </entry>
      <entry value="2" name="FORMATION_FAILSAFE_ACTION_LAND">
        <description>Switch to FORMATION_CUSTOM_MODE_LAND: land at the current position.</description>
      </entry>
    </enum>
    <enum name="FORMATION_CUSTOM_MODE">
      <description>HEARTBEAT.custom_mode (and DO_SET_MODE / SET_MODE custom mode, CURRENT_MODE.custom_mode) of the formation FCs (autopilot MAV_AUTOPILOT_GENERIC, type MAV_TYPE_QUADROTOR). The numbers use PX4's custom_mode layout, main mode in bits 16-23 and sub mode in bits 24-31, so clients that decode non-ArduPilot autopilots as PX4 (MAVSDK) name them and their PX4 commands (hold, return to launch, start mission) select the same behaviour. The layout is no claim to be PX4: the FC has none of PX4's other modes or parameters. base_mode always carries MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed and AUTO|GUIDED|STABILIZE when airborne. On the ground (booting, disarmed, armed) the mode is HOLD; arming and booting are not modes (base_mode SAFETY_ARMED, system_status BOOT/STANDBY).</description>
      <entry value="33816576" name="FORMATION_CUSTOM_MODE_TAKEOFF">
        <description>0x02040000 (PX4 AUTO.TAKEOFF): climbing to the takeoff altitude, then HOLD (or the mode it was started for, CURRENT_MODE.intended_custom_mode). Standard mode MAV_STANDARD_MODE_TAKEOFF.</description>
      </entry>
      <entry value="50593792" name="FORMATION_CUSTOM_MODE_HOLD">
        <description>0x03040000 (PX4 AUTO.LOITER): airborne, hover at the position where the mode was entered; on the ground, idle (disarmed) or motors idle (armed). Standard mode MAV_STANDARD_MODE_POSITION_HOLD.</description>
      </entry>
      <entry value="67371008" name="FORMATION_CUSTOM_MODE_MISSION">
        <description>0x04040000 (PX4 AUTO.MISSION): fly the stored mission (taking off first when started on the ground); its MAV_CMD_NAV_FORMATION_ORBIT item is the formation flight. Standard mode MAV_STANDARD_MODE_MISSION.</description>
      </entry>
      <entry value="84148224" name="FORMATION_CUSTOM_MODE_RTL">
        <description>0x05040000 (PX4 AUTO.RTL): fly straight back over home (the position at arming) at the current altitude, land there and disarm. Standard mode MAV_STANDARD_MODE_SAFE_RECOVERY.</description>
      </entry>
      <entry value="100925440" name="FORMATION_CUSTOM_MODE_LAND">
        <description>0x06040000 (PX4 AUTO.LAND): descend vertically and disarm after touchdown. Standard mode MAV_STANDARD_MODE_LAND.</description>
      </entry>
      <entry value="8388608" name="FORMATION_CUSTOM_MODE_FORMATION">
        <description>0x00800000 (main mode 128, no PX4 mode): the formation flight without the mission's other items: the cooperative path-following controller on the GCS's FORMATION_ELLIPSE (or the stored mission's orbit item), taking off first when started on the ground. No standard mode (MAV_STANDARD_MODE_NON_STANDARD); MAVSDK shows it as UNKNOWN.</description>
      </entry>
    </enum>
    <enum name="MAV_CMD">
      <entry value="42800" name="MAV_CMD_NAV_FORMATION_ORBIT" hasLocation="true" isDestination="false" mission="true">
        <description>Fly the formation ellipse until the next item (a land item) or a mode change. Mission item (MISSION_ITEM_INT) in frame MAV_FRAME_LOCAL_NED: x = centre NORTH = world y, y = centre EAST = world x, both as metres * 1e4 (MISSION_ITEM_INT local encoding). z is the flight altitude above the hall origin in metres, positive up (like MAV_CMD_NAV_TAKEOFF's altitude, NOT the NED down axis). FCs also accept MAV_FRAME_LOCAL_ENU (x = east = world x, y = north = world y, same scale). The ellipse is the mission ellipse until the GCS publishes a fitted FORMATION_ELLIPSE.</description>
        <param index="1" label="Semi-major" units="m" minValue="0">Half-axis a along the direction given by param3.</param>
        <param index="2" label="Semi-minor" units="m" minValue="0">Half-axis b, perpendicular to a.</param>
        <param index="3" label="Rotation" units="rad">Angle of the a-axis, counter-clockwise from world +x (east).</param>
        <param index="4" label="Speed" units="m/s" minValue="0">Nominal leader speed u0. 0 or NaN: keep the FC parameter FORM_U0.</param>
        <param index="5" label="Centre north">Ellipse centre, north (world y), metres * 1e4 in MISSION_ITEM_INT (metres in MISSION_ITEM / QGC WPL files).</param>
        <param index="6" label="Centre east">Ellipse centre, east (world x), metres * 1e4 in MISSION_ITEM_INT (metres in MISSION_ITEM / QGC WPL files).</param>
        <param index="7" label="Altitude" units="m">Flight altitude, metres above the hall origin, positive up.</param>
      </entry>
      <entry value="42801" name="MAV_CMD_DO_FORMATION_SLOT" mission="true" command="true">
        <description>Assign this vehicle's place in the formation: lane offset, arc slot relative to the leader, direction of travel and failsafe action. Mission item placed before MAV_CMD_NAV_FORMATION_ORBIT; also accepted as COMMAND_LONG / COMMAND_INT at any time (changes the FC parameters FORM_LANE, FORM_SLOT and FORM_DIR).</description>
        <param index="1" label="Lane offset" units="m">Lane offset s_d (level-set units of the path function; positive = outer lane).</param>
        <param index="2" label="Arc slot" units="m">Desired arc position p_i relative to the leader along the direction of travel; negative = behind the leader. 0 for the leader.</param>
        <param index="3" label="Direction" minValue="-1" maxValue="1" increment="2">Direction of travel lambda: -1 clockwise, +1 counter-clockwise.</param>
        <param index="4" label="Failsafe" enum="FORMATION_FAILSAFE_ACTION">Action when the formation failsafe triggers.</param>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="NaN"/>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="52500" name="FORMATION_ELLIPSE">
      <description>The formation ellipse fitted by the GCS to the leader's motion-capture track (or the mission ellipse until a fit is good). Unicast by the GCS to every FC at 20 Hz (mocap frame clock); one publication cycle sends the same seq and values to all vehicles. World frame: x east, y north, z up.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp of the newest leader pose used, on the GCS/mocap clock (the time base FCs synchronise to with TIMESYNC; simulated time in SITL).</field>
      <field type="uint32_t" name="seq">Publication counter, +1 per cycle, identical for all receivers of one cycle.</field>
      <field type="uint8_t" name="target_system">System ID of the receiving FC.</field>
      <field type="uint8_t" name="target_component">Component ID of the receiving FC (1).</field>
      <field type="float" name="center_x" units="m">Ellipse centre, world x (east).</field>
      <field type="float" name="center_y" units="m">Ellipse centre, world y (north).</field>
      <field type="float" name="center_z" units="m">Ellipse centre, world z (up): the leader's mean altitude.</field>
      <field type="float" name="semi_major" units="m">Half-axis a along the direction given by rotation (the GCS publishes a &gt;= b; receivers must not rely on it).</field>
      <field type="float" name="semi_minor" units="m">Half-axis b, perpendicular to a.</field>
      <field type="float" name="rotation" units="rad">Angle of the a-axis, counter-clockwise from world +x (east).</field>
      <field type="float" name="fit_rms" units="m">RMS geometric distance of the fitted leader poses from the ellipse. NaN when FROM_MISSION.</field>
      <field type="float" name="arc_coverage" units="rad">Angular extent (about the centre) of the leader poses in the fit window, 0 to 2 pi.</field>
      <field type="uint16_t" name="n_points">Number of leader poses in the fit window.</field>
      <field type="uint8_t" name="flags" enum="FORMATION_ELLIPSE_FLAGS" display="bitmask">Quality and origin of this ellipse.</field>
    </message>
    <message id="52501" name="FORMATION_NEIGHBOUR_STATE">
      <description>Event-triggered state broadcast of one vehicle (docs/control.md, neighbour prediction and event trigger): sent when the vehicle's event-trigger condition fires (and once at formation start), to the WLAN broadcast address; neighbours dead-reckon it until the next one. The sender is the header's system ID; there is no target. World frame: x east, y north.</description>
      <field type="uint64_t" name="time_usec" units="us">Trigger time t_k on the shared formation clock (GCS/mocap time base via TIMESYNC; simulated time in SITL). A retransmission of the same state keeps this value.</field>
      <field type="uint32_t" name="seq">Broadcast counter, +1 per transmission (including the initial one and any retransmission).</field>
      <field type="float" name="x" units="m">Position at t_k, world x (east).</field>
      <field type="float" name="y" units="m">Position at t_k, world y (north).</field>
      <field type="float" name="vx" units="m/s">Ground velocity at t_k, world x (east), including the command just applied.</field>
      <field type="float" name="vy" units="m/s">Ground velocity at t_k, world y (north), including the command just applied.</field>
      <field type="float" name="turn_rate" units="rad/s">Ground-course rate at t_k, CCW positive, used by the CONSTANT_TURN predictor.</field>
      <field type="float" name="speed_cmd" units="m/s">Airspeed command u_i applied at t_k.</field>
      <field type="float" name="arc" units="m">Sender's arc coordinate ell_i at t_k (docs/control.md, arc coordinate), in [0, P).</field>
      <field type="uint32_t" name="trigger_count">Number of event-trigger firings since formation start (the initial broadcast is not counted).</field>
      <field type="uint8_t" name="predictor" enum="FORMATION_PREDICTOR">Predictor the receivers should apply.</field>
      <extensions/>
      <field type="float" name="slot" units="m">Sender's arc slot p_j relative to the leader (FORM_SLOT; negative = behind), so receivers form the desired gap s_ij = p_i - p_j.</field>
      <field type="float" name="reference_arc" units="m">Leader only: the arc of the virtual reference point it tracks, at t_k (it advances at FORM_U0), so that followers know ell_0(t) as a function of time (docs/control.md, frames and kinematics). NaN from followers.</field>
    </message>
    <message id="52502" name="FORMATION_STATUS">
      <description>Formation controller telemetry of one FC, sent to the GCS (default 10 Hz, SET_MESSAGE_INTERVAL adjusts it).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since FC boot).</field>
      <field type="float" name="path_error" units="m">Metric distance from the own lane (signed, positive outside).</field>
      <field type="float" name="heading_error" units="rad">Heading error e_theta = wrap(theta - theta_d).</field>
      <field type="float" name="arc_error" units="m">Cooperative projected-arc error e_h_bar (docs/control.md, cooperative arc error), from the neighbour predictions.</field>
      <field type="float" name="usde_heading" units="rad/s">USDE estimate F_omega_hat of the heading-channel disturbance.</field>
      <field type="float" name="usde_speed" units="m/s">USDE along-track disturbance estimate d_hat.</field>
      <field type="float" name="speed_cmd" units="m/s">Airspeed command u_i.</field>
      <field type="float" name="turn_rate_cmd" units="rad/s">Turn-rate command omega_i (CCW positive).</field>
      <field type="uint32_t" name="trigger_count">Own event-trigger firings since formation start.</field>
      <field type="uint32_t" name="broadcasts_received">FORMATION_NEIGHBOUR_STATE messages received from neighbours since formation start.</field>
      <field type="float" name="neighbour_est_error" units="m">Own prediction error |x_hat_i - x_i| (what the neighbours' dead reckoning of this vehicle is off by).</field>
      <field type="uint8_t" name="estimator_health" enum="FORMATION_ESTIMATOR_HEALTH" display="bitmask">Estimator health.</field>
      <field type="uint8_t" name="formation_state" enum="FORMATION_STATE">Formation controller state.</field>
      <field type="uint32_t" name="ellipse_age_ms" units="ms">Age of the ellipse in use (since its reception). UINT32_MAX if none.</field>
      <field type="uint32_t" name="ellipse_seq">seq of the FORMATION_ELLIPSE in use; 0 if the mission ellipse is in use.</field>
    </message>
    <message id="52503" name="FORMATION_LINK_STATS">
      <description>Statistics of one direction of one emulated vehicle radio link (SITL link emulator -> GCS, 1 Hz per link and direction). Sent with the vehicle's system ID and component MAV_COMP_ID_UDP_BRIDGE (240), as a real ESP32 bridge would. All values are cumulative since the link started (a snapshot of the emulator's counters), so a lost report loses nothing; packet counts are datagrams on the radio.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp on the simulation clock.</field>
      <field type="uint8_t" name="link_id">Index of the emulated link (0-based, one per vehicle).</field>
      <field type="uint8_t" name="src_system">System ID at the sending end (255 for the GCS).</field>
      <field type="uint8_t" name="dst_system">System ID at the receiving end; 0 for a broadcast (several receivers).</field>
      <field type="uint8_t" name="direction" enum="FORMATION_LINK_DIRECTION">Direction of this link half.</field>
      <field type="uint32_t" name="sent">Datagrams offered to the radio (after bridge batching).</field>
      <field type="uint32_t" name="delivered">Original datagrams delivered (duplicates not counted).</field>
      <field type="uint32_t" name="lost">Datagrams lost on the air.</field>
      <field type="uint32_t" name="duplicated">Duplicate copies delivered.</field>
      <field type="uint32_t" name="reordered">Datagrams delivered after a datagram transmitted later.</field>
      <field type="uint32_t" name="queue_drops">Datagrams or messages tail-dropped because the UART buffer or the radio queue was full.</field>
      <field type="float" name="latency_p50" units="ms">Median one-way MAVLink message latency (send to delivery). NaN if nothing was delivered yet.</field>
      <field type="float" name="latency_p95" units="ms">95th percentile one-way message latency. NaN if nothing was delivered yet.</field>
      <field type="float" name="latency_p99" units="ms">99th percentile one-way message latency. NaN if nothing was delivered yet.</field>
      <field type="float" name="loss_rate">Fraction (0 to 1) of the transmitted datagrams lost on the air (lost / transmitted; 0 before the first transmission).</field>
    </message>
    <message id="52504" name="FORMATION_SIGNING_STATUS">
      <description>MAVLink 2 signing state of an FC (1 Hz while the FC has a key; also on REQUEST_MESSAGE). The counts are cumulative since boot: packets dropped by the FC's signature check, by cause (docs/protocol.md, section "Signing"). The key itself is never sent.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since FC boot).</field>
      <field type="uint32_t" name="key_id">First 4 bytes (big-endian) of SHA-256 of the key in use; 0 if signing is off.</field>
      <field type="uint8_t" name="flags" enum="FORMATION_SIGNING_FLAGS" display="bitmask">Signing state.</field>
      <field type="uint32_t" name="accepted">Signed packets accepted.</field>
      <field type="uint32_t" name="unsigned">Unsigned (or MAVLink 1) packets dropped.</field>
      <field type="uint32_t" name="bad_signature">Signed packets dropped because the signature did not match the key.</field>
      <field type="uint32_t" name="replay">Correctly signed packets dropped because their timestamp was not newer than the stream's last one, or more than 60 s behind the FC's clock on a new stream.</field>
      <field type="uint32_t" name="wrong_link">Packets dropped because they came on a path their claimed sender never uses (a neighbour's broadcast on the unicast path, anything but a neighbour broadcast on the group path).</field>
      <field type="uint16_t" name="setup_refused">SETUP_SIGNING messages refused (wrong target, armed, or the key could not be stored).</field>
      <field type="uint8_t" name="streams">Signed streams (system, component, link id) the FC keeps timestamps for.</field>
    </message>
  </messages>
</mavlink>
