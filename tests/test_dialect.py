"""The formation MAVLink dialect: generated module in sync with the XML, wire format, frames.

Golden bytes pin the wire format: if one of these fails after an intentional XML change,
the change alters the protocol (field order, sizes or CRC_EXTRA); update docs/protocol.md
and the golden bytes together.
"""

from __future__ import annotations

import importlib.util
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pymavlink
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega, common, development
from pymavlink.generator.mavcrc import x25crc

from firmware_model import mavlink as fm
from firmware_model.mavlink import dialect

REPO = Path(__file__).resolve().parent.parent
XML_PATH = REPO / "firmware_model" / "mavlink" / "formation.xml"
MODULE_PATH = REPO / "firmware_model" / "mavlink" / "formation_dialect.py"


def _load_generator():
    spec = importlib.util.spec_from_file_location(
        "gen_dialect", REPO / "scripts" / "gen_dialect.py"
    )
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def _xml_messages() -> list[ET.Element]:
    return ET.parse(XML_PATH).getroot().findall("./messages/message")


def _xml_message(name: str) -> ET.Element:
    (message,) = [m for m in _xml_messages() if m.get("name") == name]
    return message


def _xml_cmd_entries() -> list[ET.Element]:
    return ET.parse(XML_PATH).getroot().findall("./enums/enum[@name='MAV_CMD']/entry")


# ---------------------------------------------------------------------------------------------
# (a) the committed module is what mavgen makes of the XML


def test_generated_module_matches_xml(tmp_path):
    gen = _load_generator()
    regenerated = gen.generate_source(XML_PATH)
    out = tmp_path / "formation_dialect.py"
    assert gen.main(["--xml", str(XML_PATH), "-o", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == regenerated  # the CLI writes the same text
    committed = MODULE_PATH.read_text(encoding="utf-8")
    if committed != regenerated:
        stamp = f"pymavlink {pymavlink.__version__})"
        hint = (
            ""
            if stamp in committed
            else f" (the committed module was made with another pymavlink than {stamp[:-1]})"
        )
        pytest.fail(
            "firmware_model/mavlink/formation_dialect.py does not match formation.xml"
            f"{hint}: run `python scripts/gen_dialect.py`"
        )


def test_generation_is_path_independent(tmp_path):
    gen = _load_generator()
    copy = tmp_path / "formation.xml"
    copy.write_bytes(XML_PATH.read_bytes())
    assert gen.generate_source(copy) == gen.generate_source(XML_PATH)


def test_generator_rejects_bad_units(tmp_path):
    gen = _load_generator()
    bad = tmp_path / "formation.xml"
    text = XML_PATH.read_text(encoding="utf-8")
    bad.write_text(text.replace('units="m/s"', 'units="metres/s"', 1), encoding="utf-8")
    with pytest.raises(gen.DialectGenerationError):
        gen.generate_source(bad)


# ---------------------------------------------------------------------------------------------
# (b) round trip with golden values and golden bytes

FLAGS = (
    dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID
    | dialect.FORMATION_ELLIPSE_FLAGS_SHORT_ARC_RULE_ACTIVE
)

# name -> (sender sysid, compid, field values in XML order, golden packet hex at seq 0)
GOLDEN = {
    "FORMATION_ELLIPSE": (
        255,
        190,
        dict(
            time_usec=1_700_000_123_456,
            seq=4242,
            target_system=3,
            target_component=1,
            center_x=1.5,
            center_y=-2.25,
            center_z=1.0,
            semi_major=60.0,
            semi_minor=40.0,
            rotation=0.5,
            fit_rms=0.03125,
            arc_coverage=6.25,
            n_points=480,
            flags=FLAGS,
        ),
        "fd31000000ffbe14cd00404ae7cf8b010000921000000000c03f000010c00000803f00007042"
        "000020420000003f0000003d0000c840e00103010539ea",
    ),
    "FORMATION_NEIGHBOUR_STATE": (
        3,
        1,
        dict(
            time_usec=12_345_678,
            seq=77,
            x=10.5,
            y=-3.75,
            vx=19.5,
            vy=-4.0,
            turn_rate=-0.125,
            speed_cmd=20.25,
            arc=317.5,
            trigger_count=76,
            predictor=dialect.FORMATION_PREDICTOR_CONSTANT_TURN,
            slot=0.0,  # extension fields: zero, so truncated and the bytes are unchanged
            reference_arc=0.0,
        ),
        "fd2d000000030115cd004e61bc00000000004d00000000002841000070c000009c41000080c0"
        "000000be0000a24100c09e434c000000010a8d",
    ),
    "FORMATION_STATUS": (
        3,
        1,
        dict(
            time_boot_ms=654_321,
            path_error=0.25,
            heading_error=-0.0625,
            arc_error=1.75,
            usde_heading=0.5,
            usde_speed=-0.375,
            speed_cmd=21.5,
            turn_rate_cmd=-0.25,
            trigger_count=1000,
            broadcasts_received=3999,
            neighbour_est_error=0.046875,
            estimator_health=dialect.FORMATION_ESTIMATOR_HEALTH_VISION_OK
            | dialect.FORMATION_ESTIMATOR_HEALTH_FLOW_OK
            | dialect.FORMATION_ESTIMATOR_HEALTH_IMU_OK,
            formation_state=dialect.FORMATION_STATE_IN_FORMATION,
            ellipse_age_ms=50,
            ellipse_seq=4241,
        ),
        "fd36000000030116cd00f1fb09000000803e000080bd0000e03f0000003f0000c0be0000ac41"
        "000080bee80300009f0f00000000403d320000009110000007028354",
    ),
    "FORMATION_LINK_STATS": (
        3,
        240,
        dict(
            time_usec=99_000_000,
            link_id=2,
            src_system=255,
            dst_system=3,
            direction=dialect.FORMATION_LINK_DIRECTION_TO_VEHICLE,
            sent=2000,
            delivered=1980,
            lost=18,
            duplicated=1,
            reordered=3,
            queue_drops=2,
            latency_p50=4.5,
            latency_p95=12.0,
            latency_p99=96.0,
            loss_rate=0.0078125,
        ),
        "fd3300000003f017cd00c09ee60500000000d0070000bc07000012000000010000000300000002"
        "00000000009040000040410000c0420000003c02ff03c039",
    ),
    "FORMATION_SIGNING_STATUS": (
        3,
        1,
        dict(
            time_boot_ms=61_000,
            key_id=0x1234ABCD,
            flags=dialect.FORMATION_SIGNING_FLAGS_ON,
            accepted=5000,
            unsigned=7,
            bad_signature=2,
            replay=3,
            wrong_link=1,
            setup_refused=1,
            streams=4,
        ),
        "fd20000000030118cd0048ee0000cdab341288130000070000000200000003000000010000000100010417ff",
    ),
}


def _message(name: str, values: dict) -> dialect.MAVLink_message:
    cls = dialect.mavlink_map[getattr(dialect, f"MAVLINK_MSG_ID_{name}")]
    return cls(**values)


def test_golden_covers_every_custom_message():
    assert sorted(GOLDEN) == sorted(m.get("name") for m in _xml_messages())
    for message in _xml_messages():
        xml_fields = [f.get("name") for f in message.findall("field")]
        assert list(GOLDEN[message.get("name")][2]) == xml_fields


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_round_trip_golden(name):
    sysid, compid, values, golden_hex = GOLDEN[name]
    sender = fm.make_mav(sysid, compid)
    packet = _message(name, values).pack(sender)
    assert packet[0] == 0xFD  # MAVLink 2 magic
    assert packet.hex() == golden_hex
    assert packet[1] == len(packet) - 12  # payload length (trailing zeros truncated)
    assert (packet[5], packet[6]) == (sysid, compid)
    msg_id = int.from_bytes(packet[7:10], "little")
    assert msg_id == getattr(dialect, f"MAVLINK_MSG_ID_{name}")
    # checksum: X.25 over header and payload, then CRC_EXTRA
    crc = x25crc(packet[1:-2])
    crc.accumulate([_crc_extra_from_xml(_xml_message(name))])
    assert int.from_bytes(packet[-2:], "little") == crc.crc

    receiver = fm.make_mav(255, 190)
    decoded = receiver.parse_buffer(packet)
    assert decoded is not None and len(decoded) == 1
    (msg,) = decoded
    assert msg.get_type() == name
    assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (sysid, compid, 0)
    assert msg.to_dict() == {"mavpackettype": name, **values}


def test_nan_and_extremes_round_trip():
    values = dict(GOLDEN["FORMATION_ELLIPSE"][2])
    values.update(
        time_usec=2**64 - 1,
        seq=2**32 - 1,
        fit_rms=float("nan"),
        n_points=2**16 - 1,
        flags=dialect.FORMATION_ELLIPSE_FLAGS_FROM_MISSION,
    )
    packet = _message("FORMATION_ELLIPSE", values).pack(fm.make_mav(255, 190))
    (msg,) = fm.make_mav(1, 1).parse_buffer(packet)
    assert math.isnan(msg.fit_rms)
    assert (msg.time_usec, msg.seq, msg.n_points) == (2**64 - 1, 2**32 - 1, 2**16 - 1)


def _crc_extra_from_xml(message: ET.Element) -> int:
    """CRC_EXTRA per the MAVLink spec, computed independently of mavgen."""
    sizes = {"uint64_t": 8, "int64_t": 8, "double": 8, "uint32_t": 4, "int32_t": 4, "float": 4}
    sizes.update({"uint16_t": 2, "int16_t": 2, "uint8_t": 1, "int8_t": 1, "char": 1})
    fields = []
    for child in message:
        if child.tag == "extensions":
            break  # extension fields are not part of CRC_EXTRA
        if child.tag == "field":
            fields.append((child.get("type"), child.get("name")))
    # wire order: by base-type size, largest first, stable
    wire = sorted(fields, key=lambda f: sizes[f[0].split("[")[0]], reverse=True)
    crc = x25crc((message.get("name") + " ").encode())
    for ftype, fname in wire:
        base, _, rest = ftype.partition("[")
        crc.accumulate_str(base + " ")
        crc.accumulate_str(fname + " ")
        if rest:
            crc.accumulate([int(rest.rstrip("]"))])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


@pytest.mark.parametrize("message", _xml_messages(), ids=lambda m: m.get("name"))
def test_crc_extra_matches_spec_computation(message):
    msg_id = int(message.get("id"))
    cls = dialect.mavlink_map[msg_id]
    assert cls.msgname == message.get("name")
    assert cls.crc_extra == _crc_extra_from_xml(message)


# ---------------------------------------------------------------------------------------------
# (c) ids


def test_message_ids_unique_and_unused_upstream():
    ids = [int(m.get("id")) for m in _xml_messages()]
    assert len(ids) == len(set(ids))
    assert all(52000 <= i <= 16_777_215 for i in ids)
    for upstream in (common, ardupilotmega):
        assert not set(ids) & set(upstream.mavlink_map), upstream.__name__
    # the generated dialect has all of development.xml (which includes common.xml)
    assert set(common.mavlink_map) <= set(development.mavlink_map)
    assert set(development.mavlink_map) <= set(dialect.mavlink_map)
    assert len(dialect.mavlink_map) == len(development.mavlink_map) + len(ids)
    for name in ("AVAILABLE_MODES", "CURRENT_MODE", "AVAILABLE_MODES_MONITOR"):
        msg_id = getattr(development, f"MAVLINK_MSG_ID_{name}")
        assert dialect.mavlink_map[msg_id].crc_extra == development.mavlink_map[msg_id].crc_extra


def test_mav_cmd_ids_unique_and_unused_upstream():
    values = [int(e.get("value")) for e in _xml_cmd_entries()]
    assert len(values) == len(set(values))
    for upstream in (common, ardupilotmega):
        assert not set(values) & set(upstream.enums["MAV_CMD"]), upstream.__name__
    assert dialect.MAV_CMD_NAV_FORMATION_ORBIT in dialect.enums["MAV_CMD"]
    assert dialect.MAV_CMD_DO_FORMATION_SLOT in dialect.enums["MAV_CMD"]
    assert dialect.MAV_CMD_NAV_TAKEOFF == common.MAV_CMD_NAV_TAKEOFF  # common.xml merged in


def test_enum_values_used_by_other_modules():
    # PX4's custom_mode layout, main << 16 | sub << 24 (AUTO = 4: LOITER 3, RTL 5, ...)
    assert dialect.FORMATION_CUSTOM_MODE_HOLD == 4 << 16 | 3 << 24
    assert dialect.FORMATION_CUSTOM_MODE_RTL == 4 << 16 | 5 << 24
    assert dialect.FORMATION_CUSTOM_MODE_FORMATION == 128 << 16
    assert dialect.FORMATION_PREDICTOR_STRAIGHT == 0
    assert dialect.FORMATION_PREDICTOR_CONSTANT_TURN == 1
    assert dialect.FORMATION_FAILSAFE_ACTION_LAND == 2


# ---------------------------------------------------------------------------------------------
# (d) corruption


@pytest.mark.parametrize("offset", [3, 12, 30, -2, -1])  # seq, payload, payload, CRC lo, CRC hi
def test_corrupted_byte_is_rejected_without_raising(offset):
    _, _, values, _ = GOLDEN["FORMATION_ELLIPSE"]
    packet = bytearray(_message("FORMATION_ELLIPSE", values).pack(fm.make_mav(255, 190)))
    packet[offset] ^= 0x5A
    receiver = fm.make_mav(1, 1)
    assert receiver.robust_parsing
    decoded = receiver.parse_buffer(bytes(packet)) or []
    assert decoded, "the corrupted packet should be reported as BAD_DATA"
    assert all(m.get_type() == "BAD_DATA" for m in decoded)
    assert any("CRC" in m.reason for m in decoded)
    # the parser recovers: the next good packet decodes
    good = _message("FORMATION_ELLIPSE", values).pack(fm.make_mav(255, 190))
    after = [m for m in receiver.parse_buffer(good) or [] if m.get_type() != "BAD_DATA"]
    assert [m.get_type() for m in after] == ["FORMATION_ELLIPSE"]


def test_corrupted_byte_raises_when_not_robust():
    _, _, values, _ = GOLDEN["FORMATION_NEIGHBOUR_STATE"]
    packet = bytearray(_message("FORMATION_NEIGHBOUR_STATE", values).pack(fm.make_mav(3, 1)))
    packet[20] ^= 0xFF
    with pytest.raises(dialect.MAVError):
        fm.make_mav(1, 1, robust_parsing=False).parse_buffer(bytes(packet))


# ---------------------------------------------------------------------------------------------
# (e) frames

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


def test_frame_conventions():
    assert fm.world_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert fm.ned_to_world(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)
    assert fm.heading_world_to_yaw_ned(0.0) == pytest.approx(math.pi / 2)  # east
    assert fm.heading_world_to_yaw_ned(math.pi / 2) == pytest.approx(0.0)  # north
    assert fm.heading_world_to_yaw_ned(math.pi) == pytest.approx(-math.pi / 2)  # west
    assert fm.heading_world_to_yaw_ned(-math.pi / 2) == pytest.approx(math.pi)  # south
    assert fm.world_to_mission_local(12.5, -3.25) == (-32500, 125000)
    assert fm.mission_local_to_world(-32500, 125000) == (12.5, -3.25)


@given(finite, finite, finite)
def test_position_round_trip(x, y, z):
    assert fm.ned_to_world(*fm.world_to_ned(x, y, z)) == (x, y, z)


@given(st.floats(min_value=-50.0, max_value=50.0))
def test_heading_round_trip(theta):
    back = fm.yaw_ned_to_heading_world(fm.heading_world_to_yaw_ned(theta))
    assert -math.pi < back <= math.pi
    assert math.isclose(math.cos(back), math.cos(theta), abs_tol=1e-9)
    assert math.isclose(math.sin(back), math.sin(theta), abs_tol=1e-9)
    yaw = fm.heading_world_to_yaw_ned(theta)
    assert -math.pi < yaw <= math.pi


def test_helpers_vectorise():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(3, 100))
    n, e, d = fm.world_to_ned(*pts)
    np.testing.assert_array_equal(np.stack(fm.ned_to_world(n, e, d)), pts)
    theta = rng.uniform(-10, 10, size=100)
    yaw = fm.heading_world_to_yaw_ned(theta)
    assert isinstance(yaw, np.ndarray) and yaw.shape == theta.shape
    back = fm.yaw_ned_to_heading_world(yaw)
    np.testing.assert_allclose(np.exp(1j * back), np.exp(1j * theta), atol=1e-12)
