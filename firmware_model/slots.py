"""Slot indices of the compiled control core's flat arrays.

The compiled code takes plain float arrays: the parameter vector (in the order of
``params.CONTROL_PARAMS``), the controller state, the controller's diagnostic outputs and a
neighbour broadcast. These constants name their slots; numba folds them at compile time.
"""

from __future__ import annotations

import numpy as np

from firmware_model.layout import Layout
from firmware_model.params import CONTROL_PARAMS

_P = {p.name: i for i, p in enumerate(CONTROL_PARAMS)}
P_U0 = _P["FORM_U0"]
P_UMIN = _P["FORM_UMIN"]
P_UMAX = _P["FORM_UMAX"]
P_WMAX = _P["FORM_WMAX"]
P_DIR = _P["FORM_DIR"]
P_K1 = _P["FORM_K1"]
P_K2 = _P["FORM_K2"]
P_K3 = _P["FORM_K3"]
P_SIGMA = _P["FORM_SIGMA"]
P_HDG_MODE = _P["FORM_HDG_MODE"]
P_LANE = _P["FORM_LANE"]
P_SLOT = _P["FORM_SLOT"]
P_CINV_LO = _P["FORM_CINV_LO"]
P_CINV_HI = _P["FORM_CINV_HI"]
P_VS_W = _P["USDE_VS_W"]
P_VS_V = _P["USDE_VS_V"]
P_DMAX = _P["USDE_DMAX"]
P_JUMP = _P["USDE_JUMP"]
P_ETM_MODE = _P["ETM_MODE"]
P_ETM_PRED = _P["ETM_PRED"]
P_ETM_TAU = _P["ETM_TAU"]
P_ETM_MU = _P["ETM_MU"]
P_ETM_BETA = _P["ETM_BETA"]
P_ETM_THETA = _P["ETM_THETA"]
P_ETM_TMIN = _P["ETM_TMIN"]
P_ETM_TMAX = _P["ETM_TMAX"]
P_ETM_HORIZON = _P["ETM_HORIZON"]
P_HDG_FF = _P["FORM_HDG_FF"]
P_WIND_FF = _P["FORM_WIND_FF"]
P_SPD_LAW = _P["FORM_SPD_LAW"]
P_SIGMA_UP = _P["FORM_SIGMA_UP"]
P_TURN_USE = _P["FORM_TURN_USE"]
P_ALIGN = _P["FORM_ALIGN"]
P_U_LAG = _P["FORM_U_LAG"]
P_SIZE = len(CONTROL_PARAMS)

# controller state
_S = Layout(
    "INIT",  # 0 until the first control step initialised the USDE filters
    "MF",  # heading USDE: filtered m
    "OMEGAF",  # heading USDE: filtered applied turn rate
    "H1F",  # heading USDE: filtered known part h1
    "EHF",  # speed USDE: filtered e_h_bar
    "H2F",  # speed USDE: filtered known part h2
    "U",  # last applied airspeed command [m/s]
    "OMEGA",  # last applied turn-rate command [rad/s]
    "ETA",  # dynamic ETM internal variable [m^2]
    "TRIGGERS",  # broadcasts sent, the initial one excluded
    "WX",  # wind-vector estimate (FORM_WIND_FF) [m/s]
    "WY",
    "TICKS",  # guidance steps since the own last broadcast (ETM_TMIN, ETM_TMAX)
    "U_AIR",  # modelled actual airspeed: the commands through FORM_U_LAG [m/s]
)
S_INIT = _S["INIT"]
S_MF = _S["MF"]
S_OMEGAF = _S["OMEGAF"]
S_H1F = _S["H1F"]
S_EHF = _S["EHF"]
S_H2F = _S["H2F"]
S_U = _S["U"]
S_OMEGA = _S["OMEGA"]
S_ETA = _S["ETA"]
S_TRIGGERS = _S["TRIGGERS"]
S_WX = _S["WX"]
S_WY = _S["WY"]
S_TICKS = _S["TICKS"]
S_U_AIR = _S["U_AIR"]
S_SIZE = _S.size

# diagnostic outputs of one control step
_O = Layout(
    "U",  # airspeed command [m/s]
    "OMEGA",  # turn-rate command [rad/s]
    "EP",  # level-set path error gamma - s_d
    "PATH_M",  # metric lateral error e_p / |grad| [m]
    "ETH",  # heading (mode P) or course (mode W) error [rad]
    "EH_BAR",  # estimated cooperative arc error [m]
    "FW_HAT",  # heading-channel USDE estimate [rad/s]
    "DHAT",  # along-track disturbance estimate [m/s]
    "M",  # sliding variable m [rad]
    "H1",  # known heading part h1 [rad/s]
    "ARC",  # own arc coordinate ell [m]
    "C",  # along-track gain c_i
    "TURN_GAIN",  # course-rate gain d(course)/d(heading) the heading law inverted (1: none)
)
O_U = _O["U"]
O_OMEGA = _O["OMEGA"]
O_EP = _O["EP"]
O_PATH_M = _O["PATH_M"]
O_ETH = _O["ETH"]
O_EH_BAR = _O["EH_BAR"]
O_FW_HAT = _O["FW_HAT"]
O_DHAT = _O["DHAT"]
O_M = _O["M"]
O_H1 = _O["H1"]
O_ARC = _O["ARC"]
O_C = _O["C"]
O_TURN_GAIN = _O["TURN_GAIN"]
O_SIZE = _O.size

# one neighbour broadcast (FORMATION_NEIGHBOUR_STATE)
_B = Layout(
    "X",  # position at trigger [m]
    "Y",
    "VX",  # ground velocity at trigger [m/s]
    "VY",
    "TURN",  # ground-course rate at trigger [rad/s]
    "T",  # trigger time t_k [s]
    "SEQ",  # sequence number
    "VALID",  # 1 once a broadcast was received
)
B_X = _B["X"]
B_Y = _B["Y"]
B_VX = _B["VX"]
B_VY = _B["VY"]
B_TURN = _B["TURN"]
B_T = _B["T"]
B_SEQ = _B["SEQ"]
B_VALID = _B["VALID"]
B_SIZE = _B.size


def param_vector(values: dict[str, float] | None = None) -> np.ndarray:
    """The parameter vector from table defaults, overridden by ``values`` (validated)."""
    from firmware_model.params import validate_values

    vector = np.array([p.default for p in CONTROL_PARAMS], dtype=float)
    for name, value in validate_values(dict(values or {})).items():
        vector[_P[name]] = value
    return vector


def param_index(name: str) -> int:
    """Slot of a parameter in the vector."""
    return _P[name]
