"""The SITL control channel (sitl/runtime/control.py) through the GCS's client
(gcs/web/sitl_client.py), against a real SITL subprocess: status, wind, occluded cameras on
the Vicon wire, a killed and restored link at the GCS port, a link profile switch, refused
requests."""

from __future__ import annotations

import json
import socket
import time

import pytest
from sitl_harness import free_port_block, running_sitl

from firmware_model.mavlink import make_mav
from gcs.vicon_client import decode_object_stream
from gcs.web.sitl_client import SitlControlClient, SitlControlError


class Listener:
    """A bound UDP socket and what arrived on it (with arrival times)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)

    def collect(self, seconds: float) -> list[tuple[float, bytes]]:
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            out.append((time.monotonic(), data))
        return out

    def close(self) -> None:
        self.sock.close()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("control")
    vicon_port = free_port_block(2)
    control_port = vicon_port + 1
    vicon = Listener(vicon_port)
    args = ["--scenario", "lab", "--links", "esp32", "--vicon-port", str(vicon_port)]
    with running_sitl(tmp, *args, "--control-port", str(control_port)) as handle:
        gcs = Listener(handle.gcs_port)
        client = SitlControlClient(control_port)
        try:
            yield handle, client, vicon, gcs
        finally:
            client.close()
            gcs.close()
            vicon.close()


def _heartbeat_times(datagrams: list[tuple[float, bytes]]) -> dict[int, list[float]]:
    """Arrival times of the FCs' HEARTBEATs by system id."""
    mav = make_mav(255, 0)
    out: dict[int, list[float]] = {}
    for t, data in datagrams:
        for msg in mav.parse_buffer(data) or []:
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                out.setdefault(msg.get_srcSystem(), []).append(t)
    return out


def test_status_reports_wind_links_and_cameras(sitl) -> None:
    _, client, _, _ = sitl
    status = client.status()
    assert status["t_s"] >= 0
    assert status["wind_scale"] == pytest.approx(0.025)  # the lab scenario's
    assert {k: v["profile"] for k, v in status["vehicles"].items()} == dict.fromkeys(
        "12345", "esp32"
    )
    assert not any(v["down"] for v in status["vehicles"].values())
    assert status["cameras"] == {f"cam{k}": False for k in range(1, 7)}
    for v in status["vehicles"].values():  # truth, the FC's estimate, its command
        assert v["finite"] and len(v["position_m"]) == len(v["estimate_m"]) == 3
        assert len(v["command"]) == 2 and -5 <= v["position_m"][0] <= 5


def test_wind_scale_is_set_and_bad_values_are_refused(sitl) -> None:
    _, client, _, _ = sitl
    assert client.set_wind(0.1) == {"old_scale": pytest.approx(0.025), "scale": 0.1}
    assert client.status()["wind_scale"] == pytest.approx(0.1)
    for bad in (-1.0, 1e30):
        with pytest.raises(SitlControlError, match=r"scale must be a number in \[0, 10\]"):
            client.set_wind(bad)
    assert client.status()["wind_scale"] == pytest.approx(0.1)  # unchanged
    client.set_wind(0.025)


def test_occluded_cameras_take_the_bodies_off_the_vicon_stream(sitl) -> None:
    _, client, vicon, _ = sitl

    def bodies_per_frame(seconds: float) -> list[int]:
        return [len(decode_object_stream(d).objects) for _, d in vicon.collect(seconds)]

    seen = bodies_per_frame(0.5)
    assert len(seen) > 30 and max(seen) == 5  # 120 Hz, all five bodies
    for k in range(1, 6):  # one camera left: fewer than the two a reconstruction needs
        client.set_camera_blocked(f"cam{k}", True)
    assert client.status()["cameras"]["cam3"] is True
    vicon.collect(0.1)  # frames captured before the command are still on their way
    blind = bodies_per_frame(0.5)
    assert len(blind) > 30 and max(blind) == 0
    for k in range(1, 6):
        client.set_camera_blocked(f"cam{k}", False)
    vicon.collect(0.1)
    assert max(bodies_per_frame(0.5)) == 5
    with pytest.raises(SitlControlError, match="no camera 'cam9'"):
        client.set_camera_blocked("cam9", True)


def test_a_killed_link_goes_silent_at_the_gcs_and_comes_back(sitl) -> None:
    _, client, _, gcs = sitl
    gcs.collect(0.2)
    assert client.set_link_down(3, True) == {"vehicle": 3, "down": True}
    assert client.status()["vehicles"]["3"]["down"] is True
    t_cmd = time.monotonic()
    beats = _heartbeat_times(gcs.collect(3.0))
    late_3 = [t for t in beats.get(3, []) if t > t_cmd + 0.5]  # in flight before: allowed
    assert late_3 == []
    assert all(len(beats.get(s, [])) >= 2 for s in (1, 2, 4, 5)), beats.keys()
    client.set_link_down(3, False)
    beats = _heartbeat_times(gcs.collect(2.5))
    assert len(beats.get(3, [])) >= 1


def test_a_link_profile_switch_restarts_the_bridge_links(sitl) -> None:
    _, client, _, _ = sitl
    reply = client.set_link_profile(2, "degraded")
    assert reply == {"vehicle": 2, "old_profile": "esp32", "profile": "degraded"}
    assert client.status()["vehicles"]["2"]["profile"] == "degraded"
    with pytest.raises(SitlControlError, match="unknown link profile 'nope'"):
        client.set_link_profile(2, "nope")
    with pytest.raises(SitlControlError, match="vehicle must be a system id 1-5"):
        client.set_link_profile(9, "ideal")
    client.set_link_profile(2, "esp32")


def test_malformed_requests_get_an_error_reply(sitl) -> None:
    _, client, _, _ = sitl
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(2.0)
    try:
        for payload, expected in (
            (b"not json", "not a JSON request"),
            (b"[1, 2]", "must be a JSON object"),
            (json.dumps({"id": 7, "cmd": "fly"}).encode(), "unknown cmd 'fly'"),
        ):
            sock.sendto(payload, client.address)
            reply = json.loads(sock.recvfrom(65535)[0])
            assert reply["ok"] is False and expected in reply["error"], reply
        assert reply["id"] == 7
    finally:
        sock.close()
    assert client.status()["t_s"] > 0  # still serving
