"""Slot constants come from name tuples (firmware_model/layout.py), never numbered by hand."""

from __future__ import annotations

import importlib

import pytest

from firmware_model.layout import Layout

TABLES = {  # module: (table variable, constant prefix)
    "firmware_model.slots": [("_S", "S_"), ("_O", "O_"), ("_B", "B_")],
    "firmware_model.formation": [("_NB", "NB_")],
    "firmware_model.geometry": [("_PATH", "PATH_")],
    "firmware_model.estimator": [("_A", "A_"), ("_F", "F_"), ("_R", "R_"), ("_M", "M_")],
    "sitl.world.dynamics": [("_V", "V_"), ("_W", "W_"), ("_L", "L_")],
    "sitl.world.sensors": [("_SS", "SS_"), ("_SC", "SC_"), ("_SO", "SO_")],
    "sitl.batch.kernel": [("_A", "A_"), ("_R", "R_"), ("_N", "N_"), ("_SD", "SD_")],
}


def test_a_layout_numbers_its_names_in_order() -> None:
    layout = Layout("X", ("BLOCK", 3), "Y", start=10)
    assert dict(layout) == {"X": 10, "BLOCK": 11, "Y": 14} and layout.size == 15
    with pytest.raises(ValueError, match="named twice"):
        Layout("X", "X")


@pytest.mark.parametrize("module", sorted(TABLES))
def test_every_slot_constant_is_its_tables(module: str) -> None:
    mod = importlib.import_module(module)
    for table_name, prefix in TABLES[module]:
        table = getattr(mod, table_name)
        for name, index in table.items():
            assert getattr(mod, prefix + name) == index, prefix + name
        size = getattr(mod, prefix + "SIZE", None) or getattr(mod, prefix + "ROWS")
        assert size == table.size
