"""Encode frame dataclasses to ``can.Message`` and decode them back, with cantools, from fasmc_hil.dbc only.

The DBC's arbitration ids are those of node id 1 (its ``NodeId`` attribute); a codec built for node id n uses
CANopen-style ids ``function code | n`` (function code = DBC id & 0x780), so several drives and other traffic
share one bus. Every frame carries AUTOSAR E2E profile 2 protection computed by cantools (CRC-8 in byte 0 over
bytes 1..7 and the frame's ``E2EDataId`` attribute; alive counter in the low nibble of byte 1).

Decoding checks, in this order: the id is one of ours (else UNKNOWN_ID: foreign traffic, callers ignore it), a
classic data frame (no remote/error/FD frame), the length, the E2E CRC, every signal inside its DBC range and
every state/fault value one the DBC names. Encoding refuses non-finite and out-of-range values. Anything wrong
raises ``FrameError`` with a reason. The alive counter's sequence is checked by the receiver (alive_counter.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc
from cantools.database.can import Message as DbcMessage

from fasmc_hil.protocol.frames import (
    ControllerStatus,
    DriveStatus,
    EncoderFeedback,
    ForceCommand,
    Frame,
    QuickStop,
)
from fasmc_hil.protocol.states import FaultCode, NodeState, QuickStopSource

DBC_PATH = Path(__file__).with_name("fasmc_hil.dbc")
FUNCTION_CODE_MASK = 0x780
NODE_ID_MASK = 0x07F
MAX_NODE_ID = 127


class RejectReason(str, Enum):
    """Why a frame was refused (also the key of the rejection counters)."""

    UNKNOWN_ID = "unknown_id"
    NOT_DATA_FRAME = "not_data_frame"
    LENGTH = "length"
    CRC = "crc"
    OUT_OF_RANGE = "out_of_range"
    NON_FINITE = "non_finite"


class FrameError(ValueError):
    """A frame that cannot be encoded or that failed a check on decoding."""

    def __init__(self, reason: RejectReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class _Layout:
    """How one dataclass maps onto one DBC message: field name -> (signal name, python type)."""

    message_name: str
    signals: dict[str, tuple[str, type]]


_LAYOUTS: dict[type, _Layout] = {
    EncoderFeedback: _Layout(
        "EncoderFeedback",
        {
            "pole_counts": ("PoleCounts", int),
            "cart_counts": ("CartCounts", int),
            "counter": ("AliveCounter", int),
        },
    ),
    ForceCommand: _Layout(
        "ForceCommand",
        {
            "force_n": ("Force", float),
            "enable": ("Enable", bool),
            "fault_reset": ("FaultReset", bool),
            "counter": ("AliveCounter", int),
        },
    ),
    QuickStop: _Layout(
        "QuickStop", {"source": ("Source", QuickStopSource), "counter": ("AliveCounter", int)}
    ),
    ControllerStatus: _Layout(
        "ControllerStatus",
        {"state": ("State", NodeState), "fault": ("FaultCode", FaultCode), "counter": ("AliveCounter", int)},
    ),
    DriveStatus: _Layout(
        "DriveStatus",
        {
            "state": ("State", NodeState),
            "fault": ("FaultCode", FaultCode),
            "applied_force_n": ("AppliedForce", float),
            "rejected_frames": ("RejectedFrames", int),
            "counter": ("AliveCounter", int),
        },
    ),
}


def load_database(dbc_path: Path = DBC_PATH) -> cantools.database.can.Database:
    """The protocol's DBC as a cantools database."""
    return cantools.database.load_file(str(dbc_path))


class Codec:
    """Frames of one drive node id <-> ``can.Message``; stateless apart from lookup tables."""

    def __init__(self, node_id: int = 1, dbc_path: Path = DBC_PATH) -> None:
        if not 1 <= node_id <= MAX_NODE_ID:
            raise ValueError(f"node_id must be in 1..{MAX_NODE_ID}, got {node_id}")
        self.node_id = node_id
        self.database = load_database(dbc_path)
        dbc_node_id = int(self.database.dbc.attributes["NodeId"].value)
        self._messages: dict[type, DbcMessage] = {}
        self._ids: dict[type, int] = {}
        self._by_id: dict[int, type] = {}
        for frame_type, layout in _LAYOUTS.items():
            message = self.database.get_message_by_name(layout.message_name)
            if message.frame_id & NODE_ID_MASK != dbc_node_id:
                raise ValueError(
                    f"{layout.message_name}: DBC id {message.frame_id:#x} is not for node {dbc_node_id}"
                )
            frame_id = (message.frame_id & FUNCTION_CODE_MASK) | node_id
            self._messages[frame_type] = message
            self._ids[frame_type] = frame_id
            self._by_id[frame_id] = frame_type

    # --- lookup -----------------------------------------------------------------------------------------------
    def frame_id(self, frame_type: type) -> int:
        """Arbitration id of a frame type for this node id."""
        return self._ids[frame_type]

    def data_id(self, frame_type: type) -> int:
        """The frame's AUTOSAR E2E data id (DBC attribute E2EDataId)."""
        return int(self._messages[frame_type].dbc.attributes["E2EDataId"].value)

    def signal_range(self, frame_type: type, field_name: str) -> tuple[float, float]:
        """(minimum, maximum) of a field's signal in the DBC, physical units."""
        signal = self._messages[frame_type].get_signal_by_name(_LAYOUTS[frame_type].signals[field_name][0])
        return float(signal.minimum), float(signal.maximum)

    # --- encode -----------------------------------------------------------------------------------------------
    def encode(self, frame: Frame) -> can.Message:
        """A protected classic CAN frame; FrameError for non-finite or out-of-range values."""
        frame_type = type(frame)
        message = self._messages[frame_type]
        values: dict[str, int | float] = {"CRC": 0}
        for field_name, (signal_name, _) in _LAYOUTS[frame_type].signals.items():
            value = getattr(frame, field_name)
            value = int(value) if isinstance(value, (bool, IntEnum)) else value
            _check_range(message, signal_name, value, frame_type.__name__)
            values[signal_name] = value
        payload = message.encode(values, strict=False)  # ranges checked above, once, the same way as decode
        protected = apply_profile2_crc(payload, self.data_id(frame_type))
        return can.Message(arbitration_id=self._ids[frame_type], data=protected, is_extended_id=False)

    # --- decode -----------------------------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> Frame:
        """The frame a message carries, or FrameError naming what is wrong with it."""
        frame_type = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if frame_type is None:
            raise FrameError(
                RejectReason.UNKNOWN_ID, f"id {msg.arbitration_id:#x} is not a frame of node {self.node_id}"
            )
        name = frame_type.__name__
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            raise FrameError(RejectReason.NOT_DATA_FRAME, f"{name}: remote, error or FD frame")
        message = self._messages[frame_type]
        data = bytes(msg.data)
        if len(data) != message.length or msg.dlc != message.length:
            raise FrameError(
                RejectReason.LENGTH, f"{name}: {len(data)} bytes (dlc {msg.dlc}), expected {message.length}"
            )
        if not check_profile2_crc(data, self.data_id(frame_type)):
            raise FrameError(RejectReason.CRC, f"{name}: E2E CRC mismatch")
        decoded = message.decode(data, decode_choices=False, scaling=True)
        kwargs: dict[str, Any] = {}
        for field_name, (signal_name, python_type) in _LAYOUTS[frame_type].signals.items():
            kwargs[field_name] = _field_value(message, signal_name, python_type, decoded[signal_name], name)
        return frame_type(**kwargs)


def _check_range(message: DbcMessage, signal_name: str, value: float, frame_name: str) -> None:
    """FrameError unless a physical value is finite and inside its signal's DBC range."""
    signal = message.get_signal_by_name(signal_name)
    if not math.isfinite(value):
        raise FrameError(RejectReason.NON_FINITE, f"{frame_name}.{signal_name} = {value}")
    if not signal.minimum <= value <= signal.maximum:
        raise FrameError(
            RejectReason.OUT_OF_RANGE,
            f"{frame_name}.{signal_name} = {value} outside [{signal.minimum}, {signal.maximum}]",
        )


def _field_value(
    message: DbcMessage, signal_name: str, python_type: type, value: float, frame_name: str
) -> Any:
    """Check one decoded signal against its DBC range and convert it to the dataclass field's type."""
    _check_range(message, signal_name, value, frame_name)
    if issubclass(python_type, IntEnum):
        try:
            return python_type(int(value))
        except ValueError as error:
            raise FrameError(
                RejectReason.OUT_OF_RANGE, f"{frame_name}.{signal_name} = {value} names no value"
            ) from error
    return python_type(value)
