"""Five-minute example: fault injection - a follower loses power mid-flight and reboots.

The fleet flies with a ground station (``gcs=True``) and starts its mission by itself at
3 s (``start_at_s``), its truth metrics sampled from the formation start on; the test
kills follower 3, sees the other followers keep the formation, restarts it and sees it
boot again from its flash.
"""

import pytest

from formation_sitl.testing import SitlControlError


@pytest.mark.sitl(gcs=True, start_at_s=3.0, links="esp32", overrides=("metrics_after_s=0",))
def test_a_follower_killed_in_flight_reboots_from_its_flash(sitl_fleet):
    for sysid in sitl_fleet.sysids:
        sitl_fleet.wait_in_formation(sysid, timeout_s=60)
    rows = sitl_fleet.truth_metrics()  # one row per follower
    assert [row["id"] for row in rows] == [2, 3, 4, 5]
    assert all(row["samples"] > 0 for row in rows)
    assert sitl_fleet.control.kill(3) == {"vehicle": 3, "powered": False}
    with pytest.raises(SitlControlError, match="already off"):
        sitl_fleet.control.kill(3)
    with pytest.raises(TimeoutError, match=r"silent: \[3\]"):
        sitl_fleet.wait_heartbeats(timeout_s=1.0)
    sitl_fleet.wait_in_formation(4, timeout_s=10)  # the others fly on
    sitl_fleet.control.restart(3)
    sitl_fleet.wait_heartbeats(timeout_s=10)
