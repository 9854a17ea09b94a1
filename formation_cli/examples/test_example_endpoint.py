"""Five-minute example: one FC endpoint at simulated time, no sockets (a unit test).

Run: ``pytest examples/test_example_endpoint.py`` (needs formation-sitl installed).
"""

from firmware_model.mavlink import dialect
from formation_sitl.testing.endpoint import booted, of_type


def test_arm_is_acknowledged(tmp_path):
    endpoint, vehicle, gcs = booted(tmp_path)
    (ack,) = of_type(gcs.command(dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1), "COMMAND_ACK")
    assert ack.result == dialect.MAV_RESULT_ACCEPTED and endpoint.mode_state.armed
