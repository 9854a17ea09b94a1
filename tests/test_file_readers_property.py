"""Property tests of the file readers (issue 12): for any text, the QGC WPL, QGroundControl
.plan, formation mission TOML, parameter file and scenario readers return a valid object or
raise the project's own error naming what was wrong; never another exception
(OverflowError, struct.error, RecursionError, ...), never an object that cannot be sent or
run.

Inputs are arbitrary text plus structured text built from the values that broke things
before (NaN, infinities, 1e39, 1e300, 2^63, fractions where integers belong, huge hex).
"""

from __future__ import annotations

import math
import tempfile
from importlib import resources
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.operator.mission_file import FormationMission, load_mission_file, parse_mission_toml
from gcs.operator.mission_limits import mission_problem
from gcs.operator.param_client import FLOAT32_MAX
from gcs.operator.param_files import ParamFileError, parse_param_text, read_param_file
from gcs.operator.plan import parse_plan
from gcs.operator.wpl import MissionFileError, parse_wpl
from sitl.scenario import (
    MAX_FOLLOWER_STEPS,
    Scenario,
    ScenarioError,
    check_ranges,
    load_scenario,
    parse_scenario,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NASTY_NUMBERS = [
    "nan", "-nan", "inf", "-inf", "1e39", "-1e39", "3.4028236e38", "1e300", "-1e300",
    "1e-300", "0", "-0", "1", "-1", "1.5", "0.5", "2", "22", "21", "42800", "42801",
    "9223372036854775807", "9223372036854775808", "-9223372036854775809", "4294967296",
    "65536", "256", "0x7fffffff", "0x" + "f" * 300, "1" * 400, "1_000", "", "x", "1e",
]  # fmt: skip
number_text = st.one_of(
    st.sampled_from(NASTY_NUMBERS),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
)
arbitrary_text = st.text(max_size=400)


# ---------------------------------------------------------------- QGC WPL


@st.composite
def wpl_texts(draw) -> str:
    lines = ["QGC WPL 110"] if draw(st.booleans()) else []
    for seq in range(draw(st.integers(0, 6))):
        fields = [str(seq), "0", draw(st.sampled_from(["0", "1", "2", "7", "300"]))]
        fields.append(draw(st.sampled_from(["22", "21", "42800", "42801", "16", "99999"])))
        fields += [draw(number_text) for _ in range(7)]
        fields.append(draw(st.sampled_from(["1", "0", "2", "256", "-1", "1.5"])))
        if draw(st.integers(0, 9)) == 0:
            fields = fields[: draw(st.integers(0, 11))]
        lines.append(draw(st.sampled_from(["\t", " ", "  "])).join(fields))
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), draw(arbitrary_text))
    return "\n".join(lines)


@SETTINGS
@given(st.one_of(arbitrary_text, wpl_texts()))
def test_wpl_reader_returns_a_sendable_mission_or_a_mission_file_error(text: str) -> None:
    try:
        items = parse_wpl(text, "m.waypoints")
    except MissionFileError as exc:
        assert str(exc).startswith("m.waypoints:")
        return
    assert mission_problem(items) is None


# ---------------------------------------------------------------- QGroundControl .plan

json_number = st.one_of(
    st.sampled_from([n for n in NASTY_NUMBERS if n and n not in ("x", "1e", "1_000")]),
    st.sampled_from(["null", "true", '"1.5"', "[]", "{}", "NaN", "-Infinity", "1" * 5000]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
)


@st.composite
def plan_texts(draw) -> str:
    items = []
    for _ in range(draw(st.integers(0, 5))):
        command = draw(st.sampled_from(["22", "21", "42800", "42801", "16", "178", "99999"]))
        frame = draw(st.sampled_from(["0", "1", "2", "3", "4", "6", "13", "300", "1.5"]))
        kind = draw(st.sampled_from(['"SimpleItem"'] * 4 + ['"ComplexItem"', "7"]))
        auto = draw(st.sampled_from(["true", "false", "1", "null"]))
        params = ", ".join(draw(json_number) for _ in range(draw(st.sampled_from([7, 7, 7, 6]))))
        items.append(
            f'{{"type": {kind}, "command": {command}, "frame": {frame}, '
            f'"autoContinue": {auto}, "params": [{params}]}}'
        )
    version = draw(st.sampled_from(["1", "1", "2", '"1"']))
    text = (
        f'{{"fileType": "Plan", "version": {version}, "geoFence": {{"circles": [], '
        f'"polygons": []}}, "rallyPoints": {{"points": []}}, "mission": {{"version": 2, '
        f'"items": [{", ".join(items)}]}}}}'
    )
    if draw(st.integers(0, 9)) == 0:
        cut = draw(st.integers(0, len(text)))
        text = text[:cut] + draw(arbitrary_text) + text[cut:]
    return text


@SETTINGS
@given(st.one_of(arbitrary_text, plan_texts()))
def test_plan_reader_returns_a_sendable_mission_or_a_mission_file_error(text: str) -> None:
    try:
        items = parse_plan(text, "m.plan")
    except MissionFileError as exc:
        assert str(exc).startswith("m.plan:")
        return
    assert mission_problem(items) is None


# ---------------------------------------------------------------- formation mission TOML

MISSION_KEYS = [
    "center_x_m", "center_y_m", "semi_major_m", "semi_minor_m", "rotation_rad",
    "altitude_m", "speed_mps", "direction", "failsafe_action", "land", "colour",
]  # fmt: skip
toml_value = st.one_of(
    number_text,
    st.sampled_from(["true", '"hold"', '"land"', '"x"', "[1, 2]", "{a = 1}", "1979-05-27"]),
)


@st.composite
def mission_tomls(draw) -> str:
    values = {
        "center_x_m": "0.0", "center_y_m": "0.0", "semi_major_m": "3.0", "semi_minor_m": "2.0",
        "rotation_rad": "0.0", "altitude_m": "1.5", "speed_mps": "0.5",
    }  # fmt: skip
    for _ in range(draw(st.integers(0, 3))):
        values[draw(st.sampled_from(MISSION_KEYS))] = draw(toml_value)
    lines = [f"{k} = {v}" for k, v in values.items()]
    if draw(st.booleans()):
        table = draw(st.sampled_from(["lanes_m", "slots_m"]))
        key = draw(st.sampled_from(["2", "0", "255", "x", "99999999999999999999"]))
        lines += [f"[{table}]", f'"{key}" = {draw(toml_value)}']
    return "\n".join(lines)


@SETTINGS
@given(st.one_of(arbitrary_text, mission_tomls()))
def test_mission_toml_reader_returns_a_sendable_mission_or_a_mission_file_error(
    text: str,
) -> None:
    try:
        mission = parse_mission_toml(text, "m.toml")
    except MissionFileError as exc:
        assert str(exc).startswith("m.toml:")
        return
    assert isinstance(mission, FormationMission)
    for sysid in (1, 2, 5, 254):
        assert mission_problem(mission.to_items(sysid)) is None


# ---------------------------------------------------------------- parameter files


@st.composite
def param_texts(draw) -> str:
    lines = []
    for _ in range(draw(st.integers(0, 5))):
        name = draw(st.sampled_from(["FORM_K1", "FS_ACTION", "TKO_ALT", "X" * 17, "a b", "K"]))
        value = draw(number_text)
        if draw(st.booleans()):
            kind = draw(st.sampled_from(["6", "9", "1", "2", "0", "11", "99999999999999999999"]))
            lines.append(f"1\t1\t{name}\t{value}\t{kind}")
        else:
            lines.append(f"{name}{draw(st.sampled_from([' ', ',', '  ']))}{value}")
    return "\n".join(lines)


@SETTINGS
@given(st.one_of(arbitrary_text, param_texts()))
def test_param_reader_returns_sendable_values_or_a_param_file_error(text: str) -> None:
    try:
        entries = parse_param_text(text, "p.parm")
    except ParamFileError as exc:
        assert str(exc).startswith("p.parm:")
        return
    assert entries
    for e in entries:
        assert math.isfinite(e.value) and abs(e.value) <= FLOAT32_MAX
        if e.param_type is not None and e.param_type != 9:
            assert e.value.is_integer() or e.param_type == 10


# ---------------------------------------------------------------- scenarios

LAB_TEXT = (resources.files("sitl") / "scenarios" / "lab.toml").read_text()
SCENARIO_KEYS = [
    "duration_s", "control_dt_s", "metrics_after_s", "usde_after_s", "path.center_x_m",
    "path.semi_major_m", "path.semi_minor_m", "path.rotation_rad", "path.direction",
    "leader.x_m", "leader.heading_rad", "followers.1.x_m", "followers.2.lane_m",
    "followers.3.slot_m", "followers.4.heading_rad", "FORM_K1", "FORM_U0", "ETM_MODE",
    "vehicle.speed_lag_s", "wind.scale", "wind.gust_tau_s", "wind.model", "noise.position_std_m",
    "monte_carlo.position_spread_m", "thresholds.path_error_m", "thresholds.min_mean_interval_s",
    "links.seed_offset", "links.partitions", "links.overrides.base_latency_ms",
    "links.overrides.radio_rate_mbps", "links.overrides.batch_max_messages",
    "links.vehicles.3.uart_baud", "vicon.rate_hz", "vicon.dropout_max_frames",
    "vicon.cameras", "topology.edges", "topology", "followers", "name", "nope.x",
]  # fmt: skip
scenario_value = st.one_of(
    toml_value,
    st.sampled_from(
        [
            "[[1, 0], [2, 1], [3, 2], [4, 3]]", "[[1, 0, 1e300]]", "[[1.5, 0]]", "[[9, 0]]",
            "[[3, 0.0, 1e300]]", "[[3, 5.0, 1.0]]", "[[0, 1.0, 2.0]]", '"chain"', '"ring"',
            "[{name='a', x_m=1, y_m=1, z_m=1e300}]", "[{name='a', x_m=1, y_m=1, z_m=3}]", "[]",
        ]
    ),
)  # fmt: skip


@st.composite
def scenario_cases(draw) -> tuple[str, list[str]]:
    if draw(st.integers(0, 4)) == 0:
        return draw(arbitrary_text), []
    overrides = [
        f"{draw(st.sampled_from(SCENARIO_KEYS))}={draw(scenario_value)}"
        for _ in range(draw(st.integers(1, 3)))
    ]
    return LAB_TEXT, overrides


@SETTINGS
@given(scenario_cases())
def test_scenario_reader_returns_a_runnable_scenario_or_a_scenario_error(
    case: tuple[str, list[str]],
) -> None:
    text, overrides = case
    try:
        scenario = parse_scenario(text, "s.toml", overrides)
    except ScenarioError:
        return
    assert isinstance(scenario, Scenario)
    check_ranges(scenario)
    steps = scenario.duration_s / scenario.control_dt_s * len(scenario.followers)
    assert steps <= MAX_FOLLOWER_STEPS


# ---------------------------------------------------------------- files of any bytes

FILE_READERS = (
    ("m.waypoints", load_mission_file, MissionFileError),
    ("m.toml", load_mission_file, MissionFileError),
    ("m.plan", load_mission_file, MissionFileError),
    ("p.parm", read_param_file, ParamFileError),
    ("s.toml", load_scenario, ScenarioError),
)


@SETTINGS
@given(
    st.one_of(
        st.binary(max_size=300),
        st.text(max_size=300).map(lambda t: t.encode("utf-8", "surrogatepass")),
        wpl_texts().map(lambda t: (t + "\n\xff").encode("latin-1", "replace")),
    )
)
def test_every_file_reader_takes_any_bytes(data: bytes) -> None:
    """Not UTF-8, NUL bytes, lone surrogates: the reader's own error naming the file."""
    with tempfile.TemporaryDirectory() as folder:
        for name, read, error in FILE_READERS:
            path = Path(folder) / name
            path.write_bytes(data)
            try:
                read(path)
            except error as exc:
                assert str(path) in str(exc)
