"""CiA 301 / CiA 402 on the wire: COB-IDs, the drive state machine, PDO payloads, EMCY.

Pure functions over bytes and integers (no bus), so every frame can be checked byte by byte.

State machine (CiA 402 §6.3; statusword bits 0–3, 5, 6 decide the state)::

    NOT_READY ──auto──► SWITCH_ON_DISABLED ──shutdown 0x06──► READY_TO_SWITCH_ON
    READY_TO_SWITCH_ON ──switch on 0x07──► SWITCHED_ON
    SWITCHED_ON ──enable operation 0x0F──► OPERATION_ENABLED
    OPERATION_ENABLED ──disable operation 0x07──► SWITCHED_ON
    SWITCHED_ON ──shutdown 0x06──► READY_TO_SWITCH_ON
    any ──disable voltage 0x00──► SWITCH_ON_DISABLED
    OPERATION_ENABLED ──quick stop 0x02──► QUICK_STOP
    any ──fault──► FAULT_REACTION ──► FAULT ──fault reset (bit 7 rising)──► SWITCH_ON_DISABLED
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from drivers.types import State

__all__ = [
    "CW",
    "EMCY_FOLLOWING_ERROR",
    "EMCY_HEARTBEAT",
    "MODE_CSP",
    "MODE_HOMING",
    "MODE_IP",
    "SW",
    "State",
    "cob_emcy",
    "cob_heartbeat",
    "cob_rpdo1",
    "cob_tpdo1",
    "controlword_towards",
    "decode_emcy",
    "decode_state",
    "decode_tpdo1",
    "emcy_text",
    "encode_rpdo1",
    "statusword_for",
]

# --- COB-IDs (CiA 301 predefined connection set) ---------------------------------------------
COB_NMT = 0x000
COB_SYNC = 0x080


def cob_emcy(node_id: int) -> int:
    return 0x080 + node_id


def cob_tpdo1(node_id: int) -> int:
    return 0x180 + node_id


def cob_rpdo1(node_id: int) -> int:
    return 0x200 + node_id


def cob_heartbeat(node_id: int) -> int:
    return 0x700 + node_id


# --- Modes of operation (0x6060) --------------------------------------------------------------
MODE_IP = 7  # interpolated position
MODE_CSP = 8  # cyclic synchronous position
MODE_HOMING = 6


class NmtState(enum.IntEnum):
    """A node's NMT state as its heartbeat reports it (CiA 301, the low 7 bits of byte 0)."""

    INITIALISING = 0x00  # the boot-up message
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F

    @property
    def label(self) -> str:
        """As CiA 301 writes it (``PRE-OPERATIONAL``)."""
        return self.name.replace("_", "-")

    @classmethod
    def of(cls, byte: int) -> NmtState | None:
        """The state a heartbeat byte names, or None for a value CiA 301 does not define."""
        try:
            return cls(byte & 0x7F)
        except ValueError:
            return None


class DriveFaultKind(enum.StrEnum):
    """What a drive's fault is (decided on by code; the text is for people)."""

    EMCY = "emcy"  # an emergency frame (its error code in ``DriveFault.emcy_code``)
    STATUSWORD = "statusword"  # the statusword's fault bit
    HEARTBEAT = "heartbeat"  # no heartbeat within the consumer time
    NMT = "nmt"  # a heartbeat saying the node is not operational
    FEEDBACK = "feedback"  # SYNCs unanswered (no TPDO1)
    MALFORMED = "malformed"  # a TPDO1 that does not decode


@dataclass(frozen=True)
class DriveFault:
    """A drive's fault: its kind, the text for people, the EMCY code when it was one."""

    kind: DriveFaultKind
    text: str
    emcy_code: int | None = None

    def __str__(self) -> str:
        return self.text


class CW(enum.IntEnum):
    """Controlword 0x6040 commands (bits 0–3 and 7)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also "disable operation" from OPERATION_ENABLED
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080
    # Mode-specific bit 4: homing start (mode 6), enable interpolation (mode 7).
    BIT4 = 0x0010


class SW(enum.IntFlag):
    """Statusword 0x6041 bits."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    # bit 12: CSP "target position followed"; homing "homing attained"; IP "ip mode active"
    OP_MODE_12 = 1 << 12
    # bit 13: CSP/PP "following error"; homing "homing error"
    FOLLOWING_ERROR = 1 << 13


# (mask, value, state) in CiA 402 Table 30's order.
_STATES = (
    (0x4F, 0x00, State.NOT_READY),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP),
    (0x4F, 0x0F, State.FAULT_REACTION),
    (0x4F, 0x08, State.FAULT),
)
_STATUS_BITS = {state: value for _mask, value, state in _STATES}


def decode_state(statusword: int) -> State:
    """The drive state a statusword reports (CiA 402 Table 30)."""
    for mask, value, state in _STATES:
        if statusword & mask == value:
            return state
    return State.NOT_READY


def statusword_for(state: State, extra: int = 0) -> int:
    """A statusword reporting ``state`` (voltage enabled where the state has it) plus ``extra``."""
    bits = _STATUS_BITS[state]
    if state not in (State.NOT_READY, State.SWITCH_ON_DISABLED):
        bits |= SW.VOLTAGE_ENABLED
    return bits | SW.REMOTE | extra


def controlword_towards(state: State, target: State) -> int:
    """The next controlword on the way from ``state`` to ``target``
    (OPERATION_ENABLED or SWITCH_ON_DISABLED). FAULT needs :data:`CW.FAULT_RESET` (a rising
    edge: send ``DISABLE_VOLTAGE`` first)."""
    if target is State.OPERATION_ENABLED:
        step = {
            State.SWITCH_ON_DISABLED: CW.SHUTDOWN,
            State.READY_TO_SWITCH_ON: CW.SWITCH_ON,
            State.SWITCHED_ON: CW.ENABLE_OPERATION,
            State.OPERATION_ENABLED: CW.ENABLE_OPERATION,
            State.QUICK_STOP: CW.DISABLE_VOLTAGE,
        }
        return int(step.get(state, CW.DISABLE_VOLTAGE))
    if target is State.SWITCH_ON_DISABLED:
        return int(CW.DISABLE_VOLTAGE)
    raise ValueError(f"target must be operation enabled or switch on disabled, got {target}")


# --- PDO payloads (the mapping the master writes; see DriveNetwork.configure) ------------------
RPDO1 = struct.Struct("<Hi")  # controlword 0x6040 (u16), target position 0x607A / 0x60C1:01 (i32)
TPDO1 = struct.Struct("<Hih")  # statusword 0x6041, position actual 0x6064 (i32), torque 0x6077


def encode_rpdo1(controlword: int, target_counts: int) -> bytes:
    return RPDO1.pack(controlword & 0xFFFF, target_counts)


def decode_tpdo1(data: bytes) -> tuple[int, int, int]:
    """(statusword, position actual in counts, torque actual in ‰ of rated torque)."""
    if len(data) != TPDO1.size:
        raise ValueError(f"TPDO1 must be {TPDO1.size} bytes, got {len(data)}")
    sw, pos, torque = TPDO1.unpack(data)
    return int(sw), int(pos), int(torque)


# --- EMCY (CiA 301 §7.2.7.3): u16 error code, u8 error register, 5 bytes vendor data ----------
EMCY = struct.Struct("<HB5s")
EMCY_FOLLOWING_ERROR = 0x8611  # CiA 402: "position following error"
EMCY_HEARTBEAT = 0x8130  # CiA 301: "life guard error or heartbeat error"
_EMCY_TEXT = {
    0x0000: "error reset / no error",
    0x2310: "continuous over-current",
    0x3210: "DC link over-voltage",
    0x4310: "drive temperature too high",
    0x5441: "safe torque off / enable input inactive",
    0x7305: "incremental encoder 1 broken",
    0x8130: "heartbeat error",
    0x8611: "following error",
    0xFF00: "vendor specific",
}
_EMCY_CLASS = {
    0x1: "generic",
    0x2: "current",
    0x3: "voltage",
    0x4: "temperature",
    0x5: "device hardware",
    0x6: "device software",
    0x7: "additional modules",
    0x8: "monitoring",
    0x9: "external",
    0xF: "additional functions",
}


def decode_emcy(data: bytes) -> tuple[int, int, bytes]:
    """(error code, error register, vendor data) of an EMCY frame (8 bytes, shorter padded)."""
    code, register, vendor = EMCY.unpack(bytes(data).ljust(8, b"\0")[:8])
    return int(code), int(register), vendor


def emcy_text(code: int) -> str:
    """A readable description of an EMCY error code, e.g. ``0x8611 following error``."""
    desc = _EMCY_TEXT.get(code) or _EMCY_CLASS.get(code >> 12, "unknown")
    return f"EMCY 0x{code:04X} {desc}"
