"""Five-minute example: a MAVSDK (4.x, native binding) app against one emulated vehicle.

Run: ``pytest examples/test_example_mavsdk.py`` (needs ``pip install mavsdk``).
"""

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.param import Param


def test_mavsdk_connects_and_reads_a_parameter(sitl_vehicle):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection(sitl_vehicle.mavsdk)  # udpout://: we send first, it answers
        system = mavsdk.first_autopilot(10.0)
        assert system is not None and system.is_connected()
        assert Param(system).get_param_float("TKO_ALT") == 1.5
    finally:
        mavsdk.destroy()
