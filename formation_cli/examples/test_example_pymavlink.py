"""Five-minute example: a pymavlink client against one emulated vehicle.

Run: ``pytest examples/test_example_pymavlink.py`` (needs formation-sitl installed: its
pytest plugin gives the ``sitl_vehicle`` fixture).
"""

from pymavlink import mavutil


def test_the_vehicle_answers_a_ground_station(sitl_vehicle):
    link = mavutil.mavlink_connection(sitl_vehicle.pymavlink, source_system=255)
    try:
        link.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        beat = link.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert beat is not None and beat.get_srcSystem() == sitl_vehicle.sysid
        link.mav.param_request_read_send(sitl_vehicle.sysid, 1, b"TKO_ALT", -1)
        param = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=10)
        assert param is not None and param.param_id == "TKO_ALT" and param.param_value == 1.5
    finally:
        link.close()
