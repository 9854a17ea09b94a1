"""The formation controller's parameter table.

Every tunable of the control core is a named parameter with a MAVLink-legal id
(<= 16 characters, upper case), a default, a range, a unit and a one-line description.
The flight controllers expose exactly this table (plus their own FC parameters) over the
MAVLink parameter protocol, and scenarios/``--set`` address the same names.

Defaults are the paper scale and this project's law (docs/control.md, "Beyond the paper"):
the paper's Table 2 law and calibrated trigger are the documented ``PAPER_LAW`` overrides.
Integer-valued enums are declared ``kind="int"`` and travel as MAV_PARAM_TYPE_INT32.

The order is the MAVLink param_index and the slot order of the compiled parameter vector:
append new parameters at the end, never reorder (the kernels index the vector by the slot
constants imported from here; ``firmware_model.numba_cache`` recompiles them after any edit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

ParamKind = Literal["float", "int"]


@dataclass(frozen=True)
class ParamDef:
    """One parameter: MAVLink id, default, inclusive range, unit and description."""

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    kind: ParamKind = "float"
    choices: tuple[float, ...] = ()  # allowed values, when only some in [min, max] are

    def __post_init__(self) -> None:
        if not (1 <= len(self.name) <= 16) or not self.name.isascii():
            raise ValueError(f"parameter id {self.name!r} is not a legal MAVLink id (1-16 ASCII)")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"parameter {self.name}: default {self.default} outside range")

    def validate(self, value: float) -> float:
        """Return ``value`` as this parameter's type, or raise ValueError naming the problem."""
        if isinstance(value, bool):
            raise ValueError(f"{self.name}: boolean is not a number")
        try:
            number = float(value)
        except OverflowError as exc:  # an int beyond float range, e.g. 10**400
            raise ValueError(f"{self.name}: {value!r} is too large") from exc
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.name}: {value!r} is not a number") from exc
        if not math.isfinite(number):
            raise ValueError(f"{self.name}: {value!r} is not finite")
        if self.kind == "int" and number != round(number):
            raise ValueError(f"{self.name}: {value!r} is not an integer")
        if not self.min <= number <= self.max:
            raise ValueError(
                f"{self.name}: {value!r} outside [{self.min:g}, {self.max:g}] {self.unit}".rstrip()
            )
        if self.choices and number not in self.choices:
            allowed = ", ".join(f"{c:g}" for c in self.choices)
            raise ValueError(f"{self.name}: {value!r} is not one of {allowed}")
        return float(round(number)) if self.kind == "int" else number


HEADING_MODE_COURSE = 0  # mode W: ground-course law, no crosswind bias (default)
HEADING_MODE_PAPER = 1  # mode P: the paper-literal heading law
ETM_STATIC = 0
ETM_DYNAMIC = 1
PREDICTOR_STRAIGHT = 0  # straight-line dead reckoning (the paper)
PREDICTOR_TURN = 1  # constant turn rate of the ground velocity (better)
HEADING_FF_NONE = 0  # the paper: the USDE estimates everything but h1
HEADING_FF_CURVATURE = 1  # the desired course's turn along the ground velocity is known
HEADING_FF_WIND = 2  # and the wind triangle's course-rate gain (mode W)
SPEED_LAW_PAPER = 0  # u0 (1 - sigma tanh(k3 e_h)), inverted by c (docs/control.md, speed law)
SPEED_LAW_SATURATION_AWARE = 1  # the paper's slope, asymmetric authority, turn first

CONTROL_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FORM_U0", 20.0, 0.05, 60.0, "m/s", "nominal (leader) speed u0"),
    ParamDef("FORM_UMIN", 5.0, 0.0, 60.0, "m/s", "minimum airspeed command"),
    ParamDef("FORM_UMAX", 50.0, 0.05, 100.0, "m/s", "maximum airspeed command"),
    ParamDef("FORM_WMAX", 0.65, 0.01, 10.0, "rad/s", "turn-rate saturation omega_max"),
    ParamDef(
        "FORM_DIR", -1, -1, 1, "", "direction of travel: -1 clockwise, +1 CCW", "int", (-1, 1)
    ),
    ParamDef("FORM_K1", 0.05, 1e-4, 100.0, "1/m", "path-error gain k1 in arctan(k1 e_p)"),
    ParamDef("FORM_K2", 2.0, 1e-3, 50.0, "1/s", "heading gain k2"),
    ParamDef("FORM_K3", 0.08, 1e-4, 100.0, "1/m", "arc-error gain k3 in tanh(k3 e_h)"),
    ParamDef("FORM_SIGMA", 0.6, 0.0, 1.0, "", "speed-law authority sigma (zeta_i1)"),
    ParamDef("FORM_HDG_MODE", 0, 0, 1, "", "heading law: 0 course (W), 1 paper-literal (P)", "int"),
    ParamDef("FORM_LANE", 0.0, -1000.0, 1000.0, "m", "own lane offset s_d (level-set units)"),
    ParamDef("FORM_SLOT", 0.0, -10000.0, 10000.0, "m", "own arc slot p_i behind the leader"),
    ParamDef("FORM_CINV_LO", 0.8, 0.1, 1.0, "", "lower bound of the c-inversion, x cbar"),
    ParamDef("FORM_CINV_HI", 1.25, 1.0, 10.0, "", "upper bound of the c-inversion, x cbar"),
    ParamDef("USDE_VS_W", 0.05, 1e-3, 10.0, "s", "USDE filter time constant, heading"),
    ParamDef("USDE_VS_V", 0.3, 1e-3, 10.0, "s", "USDE filter time constant, speed"),
    ParamDef("USDE_DMAX", 10.0, 0.0, 100.0, "m/s", "clip of the along-track disturbance estimate"),
    ParamDef("ETM_MODE", 0, 0, 1, "", "event trigger: 0 static (paper), 1 dynamic (Girard)", "int"),
    ParamDef("ETM_PRED", 1, 0, 1, "", "neighbour predictor: 0 straight line, 1 const turn", "int"),
    ParamDef("ETM_TAU", 1e-6, 0.0, 1.0, "", "relative trigger gain tau"),
    ParamDef("ETM_MU", 1e-3, 1e-9, 100.0, "m^2", "absolute trigger threshold mu"),
    ParamDef("ETM_BETA", 5.0, 0.0, 1000.0, "1/s", "dynamic ETM decay rate beta"),
    ParamDef("ETM_THETA", 0.05, 1e-4, 1000.0, "s", "dynamic ETM weight theta_e"),
    ParamDef("ETM_TMIN", 0.0, 0.0, 10.0, "s", "minimum inter-event time"),
    ParamDef("USDE_JUMP", 1, 0, 1, "", "shift the speed USDE by neighbour-estimate jumps", "int"),
    ParamDef("ETM_TMAX", 0.0, 0.0, 60.0, "s", "maximum inter-event time (0: off, the paper)"),
    ParamDef("ETM_HORIZON", 0.0, 0.0, 60.0, "s", "neighbour prediction horizon, then along path"),
    ParamDef("FORM_HDG_FF", 2, 0, 2, "", "heading feedforward: 0 off, 1 curvature, 2 +wind", "int"),
    ParamDef("FORM_WIND_FF", 1, 0, 1, "", "along-track wind from a wind vector, 0 off", "int"),
    ParamDef("FORM_U_LAG", 0.0, 0.0, 10.0, "s", "airspeed response time the wind estimate assumes"),
    ParamDef("FORM_SPD_LAW", 1, 0, 1, "", "speed law: 0 paper tanh, 1 saturation-aware", "int"),
    ParamDef("FORM_SIGMA_UP", 0.6, 0.0, 5.0, "", "speed law 1: authority to catch up, x u0"),
    ParamDef("FORM_TURN_USE", 0.8, 0.05, 1.0, "", "speed law 1: turn rate for curvature, x wmax"),
    ParamDef("FORM_ALIGN", 1.2, 0.0, 3.1416, "rad", "speed law 1: heading error for u_min, 0 off"),
)

CONTROL_PARAM_BY_NAME: dict[str, ParamDef] = {p.name: p for p in CONTROL_PARAMS}

# The paper's law (Table 2 gains, its heading and speed laws, straight-line dead reckoning)
# and this project's calibrated trigger threshold: ``formation sim paper`` with these as
# ``--set NAME=VALUE`` reproduces the figures of the paper law (docs/reproduction.md).
PAPER_LAW: dict[str, float] = {
    "FORM_K1": 0.03,
    "FORM_K2": 0.5,
    "FORM_K3": 0.06,
    "FORM_SIGMA": 0.31,
    "FORM_HDG_FF": 0,
    "FORM_WIND_FF": 0,
    "FORM_SPD_LAW": 0,
    "ETM_PRED": 0,
    "ETM_MU": 2.8e-3,
}


def default_values() -> dict[str, float]:
    """The default value of every control parameter, by name."""
    return {p.name: float(p.default) for p in CONTROL_PARAMS}


def validate_values(values: dict[str, float]) -> dict[str, float]:
    """Validate a name -> value mapping against the table; unknown names are an error."""
    out = {}
    for name, value in values.items():
        definition = CONTROL_PARAM_BY_NAME.get(name)
        if definition is None:
            raise KeyError(f"unknown parameter {name!r}")
        out[name] = definition.validate(value)
    if out.get("FORM_UMIN", 0.0) > out.get("FORM_UMAX", math.inf):
        raise ValueError("FORM_UMIN must not exceed FORM_UMAX")
    return out
