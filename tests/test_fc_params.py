"""FC parameter protocol and flash persistence, driven with bytes from a fake GCS."""

from __future__ import annotations

import json
import logging
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from firmware_model.fc import flash
from firmware_model.fc.fc_params import FC_PARAMS, all_params
from firmware_model.fc.flash import MemoryFlash, ParamFlash
from firmware_model.mavlink import dialect, make_mav, param_encoding
from firmware_model.params import CONTROL_PARAM_BY_NAME, CONTROL_PARAMS
from formation_sitl.testing.endpoint import FcStack, Gcs, booted, make_fc, of_type
from sitl.runtime import flash_files
from sitl.runtime.flash_files import FileFlash, atomic_write_json, param_file

N_PARAMS = len(CONTROL_PARAMS) + len(FC_PARAMS)
REAL32 = dialect.MAV_PARAM_TYPE_REAL32
INT32 = dialect.MAV_PARAM_TYPE_INT32


def request_list(gcs: Gcs) -> list:
    return gcs.send(dialect.MAVLink_param_request_list_message(gcs.fc.sysid, 1))


def send_set(gcs: Gcs, name: str, field: float, ptype: int = REAL32) -> list:
    """PARAM_SET with ``field`` as the raw float of param_value; every reply."""
    return gcs.send(dialect.MAVLink_param_set_message(gcs.fc.sysid, 1, name.encode(), field, ptype))


def param_set(gcs: Gcs, name: str, value: float, ptype: int = REAL32):
    """PARAM_SET of ``value`` encoded byte-wise as ``ptype``; the PARAM_VALUE replies."""
    return of_type(send_set(gcs, name, param_encoding.encode(value, ptype), ptype), "PARAM_VALUE")


def value_of(msg) -> float:
    """The number a PARAM_VALUE carries (byte-wise)."""
    return param_encoding.decode(msg.param_value, msg.param_type)


def read(gcs: Gcs, name: str = "", index: int = -1) -> list:
    msg = dialect.MAVLink_param_request_read_message(gcs.fc.sysid, 1, name.encode(), index)
    return of_type(gcs.send(msg), "PARAM_VALUE")


def test_table_order_and_names() -> None:
    table = all_params()
    assert [p.name for p in table[: len(CONTROL_PARAMS)]] == [p.name for p in CONTROL_PARAMS]
    assert len(table) == N_PARAMS
    assert all(len(p.name) <= 16 for p in table)


def test_full_list_is_paced_complete_and_stable(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    first = of_type(request_list(gcs), "PARAM_VALUE")
    assert 1 <= len(first) < N_PARAMS  # not one burst
    start = gcs.now
    values = list(first)
    per_tick = []
    t = start
    while len(values) < N_PARAMS and t < start + 1.0:
        t += 0.01
        got = of_type(gcs.tick(t), "PARAM_VALUE")
        per_tick.append(len(got))
        values += got
    # 1 at once, then 8 per 10 ms tick: ~70 ms for the ~50 parameters of the table
    assert t - start <= math.ceil((N_PARAMS - 1) / 8) * 0.01 + 1e-9
    assert t - start <= 0.07 + 1e-9
    assert max(per_tick) < N_PARAMS
    assert sorted(v.param_index for v in values) == list(range(N_PARAMS))
    assert {v.param_count for v in values} == {N_PARAMS}
    by_index = {v.param_index: v.param_id for v in values}
    assert [by_index[i] for i in range(N_PARAMS)] == [p.name for p in all_params()]
    int_types = {v.param_id: v.param_type for v in values}
    assert int_types["FORM_DIR"] == dialect.MAV_PARAM_TYPE_INT32
    assert int_types["FORM_K1"] == dialect.MAV_PARAM_TYPE_REAL32
    # a second listing gives the same index for every name
    again = of_type(request_list(gcs) + gcs.run(gcs.now + 0.1, heartbeat=False), "PARAM_VALUE")
    assert {v.param_index: v.param_id for v in again} == by_index
    assert endpoint.stats.handler_errors == 0


def test_read_by_name_and_index(fc: FcStack) -> None:
    _, _, gcs = fc
    (by_name,) = read(gcs, "FORM_K2")
    default = CONTROL_PARAM_BY_NAME["FORM_K2"].default
    assert by_name.param_id == "FORM_K2" and by_name.param_value == pytest.approx(default)
    (by_index,) = read(gcs, "IGNORED", by_name.param_index)
    assert by_index.param_id == "FORM_K2"
    (sixteen,) = read(gcs, "FS_ELL_TIMEOUT")
    assert sixteen.param_id == "FS_ELL_TIMEOUT"
    assert read(gcs, "NO_SUCH_PARAM") == []
    assert read(gcs, "", N_PARAMS + 3) == []


def test_set_get_round_trip_and_on_change(fc: FcStack) -> None:
    _, vehicle, gcs = fc
    (echo,) = param_set(gcs, "FORM_K1", 0.07)
    assert echo.param_id == "FORM_K1" and echo.param_value == pytest.approx(0.07)
    assert echo.param_count == N_PARAMS
    (got,) = read(gcs, "FORM_K1")
    assert got.param_value == pytest.approx(0.07)
    assert vehicle.params["FORM_K1"] == pytest.approx(0.07)
    (echo,) = param_set(gcs, "FORM_DIR", 1, INT32)
    assert value_of(echo) == 1.0 and echo.param_type == INT32
    assert vehicle.params["FORM_DIR"] == 1.0


def test_float32_value_on_a_bound_is_accepted(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    (echo,) = param_set(gcs, "FORM_WMAX", float(np.float32(0.01)))  # float32(0.01) < 0.01
    assert echo.param_value == pytest.approx(0.01)
    assert endpoint.params.get("FORM_WMAX") == 0.01


def _packed(msg) -> bytes:
    """The payload bytes of ``msg`` as MAVLink 2 sends them (trailing zeros kept)."""
    mav = make_mav(1, 1)
    frame = msg.pack(mav)
    return frame[10 : 10 + frame[1]]


def test_param_value_payload_bytes_are_bytewise(fc: FcStack) -> None:
    """The table of docs/protocol.md (design 3.1): INT32 as its four bytes, REAL32 as is."""
    endpoint, _, gcs = fc
    param_set(gcs, "FS_ACTION", 1, INT32)
    index = endpoint.params.index_of("FS_ACTION")
    (value,) = read(gcs, "FS_ACTION")
    assert value.param_value == struct.unpack("<f", bytes([1, 0, 0, 0]))[0]  # 1.4e-45
    payload = _packed(value)
    assert payload[:4] == bytes([1, 0, 0, 0])
    assert payload[4:8] == struct.pack("<HH", N_PARAMS, index)
    assert payload[8:18] == b"FS_ACTION\x00" and payload[-1] == INT32
    (tko,) = read(gcs, "TKO_ALT")
    assert _packed(tko)[:4] == bytes.fromhex("0000c03f") and _packed(tko)[-1] == REAL32
    # FORM_DIR -1 is the bit pattern 0xFFFFFFFF (a quiet NaN as a float): it survives
    param_set(gcs, "FORM_DIR", -1, INT32)
    (direction,) = read(gcs, "FORM_DIR")
    assert _packed(direction)[:4] == b"\xff\xff\xff\xff" and value_of(direction) == -1.0


def test_every_int_parameter_range_survives_the_bytewise_round_trip() -> None:
    for p in all_params():
        if p.kind == "int":
            for v in (p.min, p.max, p.default):
                assert param_encoding.bytewise_exact(v, INT32), (p.name, v)


@pytest.mark.parametrize("ptype", [1, 2, 3, 4, 5, 6])
def test_every_integer_type_sets_an_int32_parameter_bytewise(fc: FcStack, ptype: int) -> None:
    endpoint, _, gcs = fc
    (echo,) = param_set(gcs, "FS_ACTION", 2, ptype)
    assert endpoint.params.get("FS_ACTION") == 2.0
    assert echo.param_type == INT32 and value_of(echo) == 2.0


def test_real32_typed_set_of_an_int32_parameter_is_taken_by_value(fc: FcStack) -> None:
    """MAVProxy's path: an untyped parameter is sent as REAL32 3.0."""
    endpoint, _, gcs = fc
    (echo,) = of_type(send_set(gcs, "FS_ACTION", 2.0, REAL32), "PARAM_VALUE")
    assert endpoint.params.get("FS_ACTION") == 2.0
    assert echo.param_type == INT32 and _packed(echo)[:4] == bytes([2, 0, 0, 0])


_OLD_BITS_2 = param_encoding.encode(2, INT32)


@pytest.mark.parametrize(
    ("name", "field", "ptype", "reason"),
    [
        ("FORM_K1", 1000.0, REAL32, "outside"),  # above max
        ("FORM_U0", -1.0, REAL32, "outside"),  # below min
        ("FORM_DIR", 0.5, REAL32, "not an integer"),  # REAL32 for an INT32 parameter
        ("FS_ACTION", param_encoding.encode(7, INT32), INT32, "outside"),  # out of the enum
        ("FS_ACTION", 2.0, INT32, "outside"),  # C-cast 2.0 is 1073741824 byte-wise
        ("FORM_K1", float("nan"), REAL32, "not finite"),
        ("FORM_K1", 0.05, 0, "not a MAV_PARAM_TYPE"),  # not a numeric type
        ("FORM_K1", _OLD_BITS_2, INT32, "REAL32"),  # integer type for a REAL32 parameter
        ("FS_ACTION", _OLD_BITS_2, dialect.MAV_PARAM_TYPE_INT64, "64-bit"),
        ("FS_ACTION", _OLD_BITS_2, dialect.MAV_PARAM_TYPE_UINT64, "64-bit"),
        ("FORM_K1", 0.05, dialect.MAV_PARAM_TYPE_REAL64, "64-bit"),
        ("FORM_UMIN", 55.0, REAL32, "FORM_UMAX"),  # above FORM_UMAX (cross rule)
    ],
)
def test_rejected_set_echoes_the_old_value(
    fc: FcStack, tmp_path: Path, name, field, ptype, reason, caplog
) -> None:
    endpoint, vehicle, gcs = fc
    old = endpoint.params.get(name)
    vehicle.params.clear()
    with caplog.at_level(logging.WARNING):
        out = send_set(gcs, name, field, ptype)
    (echo,) = of_type(out, "PARAM_VALUE")
    assert echo.param_id == name
    assert value_of(echo) == pytest.approx(old)
    assert endpoint.params.get(name) == old
    assert name not in vehicle.params
    assert "rejected" in caplog.text
    text = "".join(m.text for m in of_type(out, "STATUSTEXT"))
    assert text.startswith(f"Param {name} not set") and reason in text, text
    assert of_type(out, "STATUSTEXT")[0].severity == dialect.MAV_SEVERITY_WARNING
    assert not param_file(tmp_path, 1).exists()


def test_unknown_name_changes_nothing_and_sends_nothing(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    before = endpoint.params.values
    assert param_set(gcs, "NOT_A_PARAM", 1.0) == []
    assert endpoint.params.values == before


def test_param_error_option(tmp_path: Path) -> None:
    _, _, gcs = booted(tmp_path, send_param_error=True)
    msg = dialect.MAVLink_param_set_message(1, 1, b"NOT_A_PARAM", 1.0, 9)
    (error,) = of_type(gcs.send(msg), "PARAM_ERROR")
    assert error.error == dialect.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert error.param_id == "NOT_A_PARAM"


def test_persistence_across_a_new_endpoint(fc: FcStack, tmp_path: Path) -> None:
    _, _, gcs = fc
    param_set(gcs, "FORM_K3", 0.2)
    param_set(gcs, "FS_ACTION", 2.0, dialect.MAV_PARAM_TYPE_INT32)
    fc2, vehicle2, gcs2 = make_fc(tmp_path)
    assert fc2.params.get("FORM_K3") == pytest.approx(0.2)
    assert vehicle2.params["FORM_K3"] == pytest.approx(0.2)
    assert fc2.mode_config.failsafe_action == 2
    (got,) = read(gcs2, "FORM_K3")
    assert got.param_value == pytest.approx(0.2)
    # other vehicles in the same flash directory are independent
    fc3, _, _ = make_fc(tmp_path, sysid=3)
    assert fc3.params.get("FORM_K3") == pytest.approx(CONTROL_PARAM_BY_NAME["FORM_K3"].default)


def test_crash_during_write_keeps_the_old_file(fc: FcStack, tmp_path: Path, monkeypatch) -> None:
    endpoint, _, gcs = fc
    param_set(gcs, "FORM_K3", 0.2)
    path = param_file(tmp_path, 1)
    before = path.read_bytes()

    def crash(fd: int) -> None:
        raise OSError("power lost")

    monkeypatch.setattr(flash_files.os, "fsync", crash)
    (echo,) = param_set(gcs, "FORM_K3", 0.3)
    assert echo.param_value == pytest.approx(0.2), "not persisted -> rejected, old value"
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name], "no temp file left behind"
    monkeypatch.undo()
    assert make_fc(tmp_path)[0].params.get("FORM_K3") == pytest.approx(0.2)


def test_crash_before_replace_keeps_the_old_file(tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "doc.json"
    atomic_write_json(target, {"a": 1})

    def crash(src: str, dst: str) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(flash_files.os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_json(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(os.listdir(tmp_path)) == ["doc.json"]


def test_load_ignores_unknown_and_invalid_values(tmp_path: Path, caplog) -> None:
    path = param_file(tmp_path, 1)
    path.write_text(
        json.dumps(
            {
                "format": flash.PARAMS_FORMAT,
                "version": 1,
                "params": {"FORM_K1": 0.05, "BOGUS": 1.0, "FORM_DIR": 0.5, "FORM_U0": "x"},
            }
        )
    )
    with caplog.at_level(logging.WARNING):
        report = ParamFlash(FileFlash(tmp_path), 1, all_params()).load()
    assert report.values["FORM_K1"] == 0.05
    assert report.values["FORM_DIR"] == -1.0
    assert report.unknown == ["BOGUS"]
    assert sorted(report.invalid) == ["FORM_DIR", "FORM_U0"]
    assert report.ignored == 3
    assert "BOGUS" in caplog.text
    fc, _, _ = make_fc(tmp_path)
    assert fc.params.load_report.ignored == 3
    assert fc.params.get("FORM_K1") == 0.05


@pytest.mark.parametrize("content", ["{not json", '["a list"]', '{"format": "other"}'])
def test_corrupt_file_is_moved_aside_and_defaults_used(tmp_path: Path, content, caplog) -> None:
    path = param_file(tmp_path, 1)
    path.write_text(content)
    with caplog.at_level(logging.WARNING):
        fc, _, _ = make_fc(tmp_path)
    assert fc.params.load_report.corrupt
    assert fc.params.get("FORM_K1") == CONTROL_PARAM_BY_NAME["FORM_K1"].default
    assert not path.exists()
    assert path.with_name(path.name + ".corrupt").read_text() == content
    assert "corrupt" in caplog.text


def test_reboot_reloads_parameters_from_flash(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    param_set(gcs, "FORM_K2", 0.9)
    endpoint.params._values["FORM_K2"] = 0.1  # RAM corrupted behind the service's back
    gcs.command(dialect.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert endpoint.boot_count == 2 and vehicle.reboots == 1
    assert endpoint.params.get("FORM_K2") == pytest.approx(0.9)


def test_validate_refuses_an_int_beyond_float_range_with_a_value_error() -> None:
    from firmware_model.params import CONTROL_PARAM_BY_NAME

    with pytest.raises(ValueError, match="too large"):
        CONTROL_PARAM_BY_NAME["FORM_K1"].validate(10**400)


def test_memory_flash_keeps_documents_and_moves_corrupt_ones_aside(caplog) -> None:
    memory = MemoryFlash()
    store = ParamFlash(memory, 4, all_params())
    assert store.load().missing
    store.save({"FORM_K3": 0.2})
    assert ParamFlash(memory, 4, all_params()).load().values["FORM_K3"] == 0.2
    memory.documents["fc4_params.json"] = b"{not json"
    with caplog.at_level(logging.WARNING):
        report = ParamFlash(memory, 4, all_params()).load()
    assert report.corrupt and report.values["FORM_K3"] == CONTROL_PARAM_BY_NAME["FORM_K3"].default
    assert memory.documents == {"fc4_params.json.corrupt": b"{not json"}
    assert "corrupt" in caplog.text


def test_boot_removes_leftovers_of_interrupted_writes_of_its_own_documents(
    tmp_path: Path, caplog
) -> None:
    """A write killed before os.replace leaves `.<name>.<random>.tmp`; the FC's boot
    deletes those of its own documents and no other vehicle's (workers share the folder)."""
    store_params = flash_files.store_params
    store_params(tmp_path, 1, {"FORM_K1": 0.05})
    own = [tmp_path / ".fc1_params.json.abc123.tmp", tmp_path / ".fc1_mission.json.x_9.tmp"]
    foreign = [tmp_path / ".fc2_params.json.abc123.tmp", tmp_path / ".fc11_params.json.q.tmp"]
    for leftover in own + foreign:
        leftover.write_bytes(b'{"format": "formation-fc-par')  # a write cut short
    with caplog.at_level(logging.WARNING):
        fc, _, _ = make_fc(tmp_path)
    assert fc.params.get("FORM_K1") == 0.05  # the document itself is untouched
    assert not any(p.exists() for p in own)
    assert all(p.exists() for p in foreign)
    assert "leftover" in caplog.text
    assert FileFlash(tmp_path).remove_stale("fc2_params.json") == 1
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".tmp") == [
        ".fc11_params.json.q.tmp"
    ]
