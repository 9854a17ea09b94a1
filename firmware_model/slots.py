"""Slot indices of the compiled control core's flat arrays.

The compiled code takes plain float arrays: the parameter vector (in the order of
``params.CONTROL_PARAMS``), the controller state, the controller's diagnostic outputs and a
neighbour broadcast. These constants name their slots; numba folds them at compile time.
"""

from __future__ import annotations

import numpy as np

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
S_INIT = 0  # 0 until the first control step initialised the USDE filters
S_MF = 1  # heading USDE: filtered m
S_OMEGAF = 2  # heading USDE: filtered applied turn rate
S_H1F = 3  # heading USDE: filtered known part h1
S_EHF = 4  # speed USDE: filtered e_h_bar
S_H2F = 5  # speed USDE: filtered known part h2
S_U = 6  # last applied airspeed command [m/s]
S_OMEGA = 7  # last applied turn-rate command [rad/s]
S_ETA = 8  # dynamic ETM internal variable [m^2]
S_TRIGGERS = 9  # broadcasts sent, the initial one excluded
S_WX = 10  # wind-vector estimate (FORM_WIND_FF) [m/s]
S_WY = 11
S_TICKS = 12  # guidance steps since the own last broadcast (ETM_TMIN, ETM_TMAX)
S_U_AIR = 13  # modelled actual airspeed: the commands through FORM_U_LAG [m/s]
S_SIZE = 14

# diagnostic outputs of one control step
O_U = 0  # airspeed command [m/s]
O_OMEGA = 1  # turn-rate command [rad/s]
O_EP = 2  # level-set path error gamma - s_d
O_PATH_M = 3  # metric lateral error e_p / |grad| [m]
O_ETH = 4  # heading (mode P) or course (mode W) error [rad]
O_EH_BAR = 5  # estimated cooperative arc error [m]
O_FW_HAT = 6  # heading-channel USDE estimate [rad/s]
O_DHAT = 7  # along-track disturbance estimate [m/s]
O_M = 8  # sliding variable m [rad]
O_H1 = 9  # known heading part h1 [rad/s]
O_ARC = 10  # own arc coordinate ell [m]
O_C = 11  # along-track gain c_i
O_TURN_GAIN = 12  # course-rate gain d(course)/d(heading) the heading law inverted (1: none)
O_SIZE = 13

# one neighbour broadcast (FORMATION_NEIGHBOUR_STATE)
B_X = 0  # position at trigger [m]
B_Y = 1
B_VX = 2  # ground velocity at trigger [m/s]
B_VY = 3
B_TURN = 4  # ground-course rate at trigger [rad/s]
B_T = 5  # trigger time t_k [s]
B_SEQ = 6  # sequence number
B_VALID = 7  # 1 once a broadcast was received
B_SIZE = 8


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
