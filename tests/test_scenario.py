"""Scenario loading, validation and --set overrides: errors name the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_model.geodesy import GeodeticOrigin
from sitl.scenario import ScenarioError, load_scenario, scenario_names


def test_shipped_scenarios_load() -> None:
    assert {"paper", "lab"} <= set(scenario_names())
    paper = load_scenario("paper")
    assert paper.path.ellipse.semi_major_m == 120.0
    assert len(paper.followers) == 4
    assert [f.lane_m for f in paper.followers] == [0.0, 20.0, 0.0, 20.0]
    assert paper.control_values(1)["FORM_LANE"] == 20.0
    lab = load_scenario("lab")
    assert lab.control["FORM_UMAX"] <= 1.0  # quadcopter speeds


def test_a_scenario_loads_from_a_path(tmp_path: Path) -> None:
    src = Path(__file__).parents[1] / "sitl" / "scenarios" / "paper.toml"
    copy = tmp_path / "mine.toml"
    copy.write_text(src.read_text().replace('name = "paper"', 'name = "mine"'))
    assert load_scenario(copy).name == "mine"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("wind.gusty=1", "wind.gusty: unknown key"),
        ("wind.scale=-1", "wind.scale: must be >= 0"),
        ("wind.model='storm'", "wind.model"),
        ("path.semi_minor_m=0", "path.semi_minor_m: must be >= 0.1"),
        ("path.direction=2", "path.direction"),
        ("FORM_K1=-3", "control.FORM_K1"),
        ("control.FORM_K9=1", "control.FORM_K9: unknown parameter"),
        ("ETM_MODE=0.5", "ETM_MODE"),
        ("followers.9.lane_m=1", "followers.9: index must be 1..4"),
        ("followers.2.lane_m='wide'", "followers.2.lane_m: expected a number"),
        ("topology='ring'", "topology.name: unknown topology 'ring'"),
        ("control_dt_s=0.5", "control_dt_s"),
        ("duration_s", "expected key=value"),
        ("vicon.latency_max_s=0.001", "vicon.latency_max_s: must be >= latency_min_s"),
        ("vicon.hall_x_m=0", "vicon.hall_x_m: must be positive"),
        ("vicon.cameras=[{name='a', x_m=1, y_m=1, z_m=3, fov_deg=200}]", "vicon.cameras.1.fov_deg"),
        ("vicon.cameras=[{name='a', x_m=1}]", "vicon.cameras.1.y_m: missing"),
        ("origin.latitude_deg=91", "origin.latitude_deg: must be <= 90"),
        ("origin.longitude_deg=-180.5", "origin.longitude_deg: must be >= -180"),
        ("origin.altitude_m=20000", "origin.altitude_m: must be <= 10000"),
        ("origin.altitude_m=nan", "origin.altitude_m"),
        ("origin.lat=1", "origin.lat: unknown key"),
    ],
)
def test_bad_overrides_name_the_key(override: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message.replace(".", r"\.").replace("(", r"\(")):
        load_scenario("paper", [override])


def test_overrides_apply() -> None:
    s = load_scenario("paper", ["followers.2.lane_m=5", "FORM_K1=0.05", "wind.scale=0.5"])
    assert s.followers[1].lane_m == 5.0
    assert s.control["FORM_K1"] == 0.05
    assert s.wind.scale == 0.5


def test_origin_defaults_to_px4_sitl_home_and_reaches_the_fcs(tmp_path: Path) -> None:
    from sitl.runtime.fleet import build_fleet

    assert load_scenario("paper").origin.geodetic() == GeodeticOrigin()
    s = load_scenario("lab", ["origin.latitude_deg=-33.5", "origin.altitude_m=-12"])
    assert s.origin.geodetic() == GeodeticOrigin(-33.5, 8.545594, -12.0)
    fleet = build_fleet(s, 1, tmp_path, np.random.default_rng(0))
    assert {u.endpoint.geodetic_origin for u in fleet.units} == {s.origin.geodetic()}


def test_vicon_cameras_come_from_the_scenario() -> None:
    from sitl.runtime.vicon_feed import vicon_config

    default = vicon_config(load_scenario("lab").vicon)
    assert len(default.cameras) == 6
    assert {c.position_m for c in default.cameras} >= {(-5.0, -4.0, 3.0), (5.0, 4.0, 3.0)}
    cams = "[{name='n', x_m=0, y_m=6, z_m=4}, {name='s', x_m=0, y_m=-6, z_m=4, fov_deg=70}]"
    custom = load_scenario("lab", [f"vicon.cameras={cams}", "vicon.position_noise_std_m=0.001"])
    config = vicon_config(custom.vicon)
    assert [(c.name, c.position_m, c.fov_deg) for c in config.cameras] == [
        ("n", (0.0, 6.0, 4.0), 90.0),
        ("s", (0.0, -6.0, 4.0), 70.0),
    ]
    assert config.pos_noise_std_m == 0.001


def test_custom_edge_topology(tmp_path: Path) -> None:
    s = load_scenario(
        "paper", ["topology.edges=[[1, 0], [2, 1], [3, 2], [4, 3]]", "topology.name='line'"]
    )
    topo = s.topology.build(4)
    assert topo.leader_weights.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert topo.adjacency[1, 0] == topo.adjacency[0, 1] == 1.0
    with pytest.raises(ScenarioError, match="topology"):
        load_scenario("paper", ["topology.edges=[[2, 3]]"])  # nobody reaches the leader


def test_bad_files_say_where(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text('name = "x"\n[path\ncenter_x_m = 1\n')
    with pytest.raises(ScenarioError, match=r"broken\.toml.*line 2"):
        load_scenario(broken)
    missing = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError, match="missing.toml: cannot read"):
        load_scenario(missing)
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    incomplete = tmp_path / "incomplete.toml"
    incomplete.write_text('name = "x"\n')
    with pytest.raises(ScenarioError, match="incomplete.toml: path: missing"):
        load_scenario(incomplete)


def test_parameter_doc_is_generated_from_the_table() -> None:
    import importlib.util

    script = Path(__file__).parents[1] / "scripts" / "gen_param_doc.py"
    spec = importlib.util.spec_from_file_location("gen_param_doc", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.DOC.read_text() == module.render(), "run python scripts/gen_param_doc.py"


def test_parameter_ids_are_legal_and_unique() -> None:
    from firmware_model.params import CONTROL_PARAMS, validate_values

    names = [p.name for p in CONTROL_PARAMS]
    assert len(names) == len(set(names))
    assert all(len(n) <= 16 and n.isupper() for n in names)
    with pytest.raises(KeyError, match="NOPE"):
        validate_values({"NOPE": 1})
    with pytest.raises(ValueError, match="FORM_UMIN must not exceed"):
        validate_values({"FORM_UMIN": 30, "FORM_UMAX": 20})
