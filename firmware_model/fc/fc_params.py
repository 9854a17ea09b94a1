"""The flight controller's own parameters (besides the control table of firmware_model.params).

The FC exposes ``all_params()``: the control parameters first, in table order, then these,
in this order. The order is the stable PARAM_VALUE ``param_index``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from firmware_model.params import CONTROL_PARAMS, ParamDef

FC_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FS_ACTION", 1, 0, 2, "", "failsafe action: 0 continue, 1 hold, 2 land", "int"),
    ParamDef("FS_ELL_TIMEOUT", 1.0, 0.0, 60.0, "s", "ellipse loss failsafe timeout (0 = off)"),
    ParamDef("FS_GCS_TIMEOUT", 5.0, 0.0, 300.0, "s", "GCS heartbeat loss failsafe timeout (0 off)"),
    ParamDef("TKO_ALT", 1.5, 0.2, 500.0, "m", "default takeoff altitude above the hall origin"),
    ParamDef("TKO_SPEED", 0.5, 0.05, 10.0, "m/s", "climb speed during takeoff"),
    ParamDef("LND_SPEED", 0.3, 0.05, 5.0, "m/s", "descent speed during landing"),
    ParamDef("LND_DISARM_S", 1.0, 0.0, 30.0, "s", "time on the ground before auto-disarm"),
    ParamDef("VIS_TIMEOUT", 0.5, 0.05, 10.0, "s", "vision fix considered lost after this age"),
    ParamDef("SR_STATUS_HZ", 10.0, 0.0, 50.0, "Hz", "default FORMATION_STATUS rate (0 = off)"),
    ParamDef("SR_POS_HZ", 10.0, 0.0, 50.0, "Hz", "default ATTITUDE/LOCAL_POSITION_NED rate"),
    ParamDef(
        "FS_VIS_TIMEOUT", 2.0, 0.2, 30.0, "s", "dead reckoning without vision -> DIVERGED, failsafe"
    ),
    ParamDef(
        "MAV_GCS_SYSID",
        255,
        0,
        255,
        "",
        "ground station system id: the one sender of ellipses, vision fixes and the"
        " failsafe's heartbeat (0 = any sender)",
        "int",
    ),
    ParamDef("WPN_SPEED", 0.5, 0.05, 60.0, "m/s", "mission waypoint speed (DO_CHANGE_SPEED -2)"),
    ParamDef("WPN_ACC_RAD", 0.3, 0.05, 100.0, "m", "default waypoint acceptance radius"),
    ParamDef("WPN_ALT_RAD", 0.2, 0.05, 50.0, "m", "waypoint arrival: vertical tolerance"),
    ParamDef("WPN_ACCEL", 0.5, 0.05, 20.0, "m/s^2", "waypoint approach deceleration"),
)

FC_PARAM_BY_NAME: dict[str, ParamDef] = {p.name: p for p in FC_PARAMS}


def all_params(defaults: Mapping[str, float] | None = None) -> tuple[ParamDef, ...]:
    """Every parameter the FC exposes, in the stable PARAM_VALUE index order.

    ``defaults`` replaces factory defaults (e.g. a lab scenario's gains for a fresh flash);
    each must be valid for its parameter.
    """
    table = tuple(
        replace(p, default=p.validate(defaults[p.name])) if defaults and p.name in defaults else p
        for p in CONTROL_PARAMS + FC_PARAMS
    )
    names = [p.name for p in table]
    if len(set(names)) != len(names):
        raise ValueError("duplicate parameter names between control and FC tables")
    return table
