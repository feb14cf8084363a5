"""The CAN protocol between the controller and the drive: DBC, codec, alive counters, states, encoder scaling."""

from fasmc_hil.protocol.alive_counter import (
    AliveCounterCheck,
    CounterCheck,
    CounterStatus,
    next_alive_counter,
)
from fasmc_hil.protocol.codec import DBC_PATH, Codec, FrameError, RejectReason, load_database
from fasmc_hil.protocol.frames import (
    ControllerStatus,
    DriveStatus,
    EncoderFeedback,
    ForceCommand,
    Frame,
    QuickStop,
)
from fasmc_hil.protocol.states import FaultCode, NodeState, QuickStopSource

__all__ = [
    "DBC_PATH",
    "AliveCounterCheck",
    "Codec",
    "ControllerStatus",
    "CounterCheck",
    "CounterStatus",
    "DriveStatus",
    "EncoderFeedback",
    "FaultCode",
    "ForceCommand",
    "Frame",
    "FrameError",
    "NodeState",
    "QuickStop",
    "QuickStopSource",
    "RejectReason",
    "load_database",
    "next_alive_counter",
]
