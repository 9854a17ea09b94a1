"""Operator services: missions, parameters, commands and telemetry logs (docs/operator.md).

``Operator`` (async) and ``OperatorThread`` (sync wrapper) talk to the vehicles' API ports;
``FormationMission`` / ``load_mission_file`` describe what to upload.
"""

from firmware_model.mission import MissionItem
from gcs.operator.api import Operator, OperatorThread
from gcs.operator.command_client import CommandTiming
from gcs.operator.mission_client import MissionTiming, MissionTransferError
from gcs.operator.mission_file import FormationMission, load_mission_file
from gcs.operator.param_client import ParamFetchError, ParamTiming
from gcs.operator.results import (
    CommandResult,
    OperatorError,
    ParamSetResult,
    TransferResult,
    VehicleTimeoutError,
)
from gcs.operator.wpl import MissionFileError

__all__ = [
    "CommandResult",
    "CommandTiming",
    "FormationMission",
    "MissionFileError",
    "MissionItem",
    "MissionTiming",
    "MissionTransferError",
    "Operator",
    "OperatorError",
    "OperatorThread",
    "ParamFetchError",
    "ParamSetResult",
    "ParamTiming",
    "TransferResult",
    "VehicleTimeoutError",
    "load_mission_file",
]
