"""A simulated CiA 402 position drive: a canopen ``LocalNode`` with a motor model.

The node answers SDO (canopen's server, on :func:`~drivers.cia402.od.make_object_dictionary`),
obeys NMT and produces its heartbeat (canopen's ``NmtSlave``), decodes RPDO1 and encodes TPDO1
from the mapping the master wrote into 0x1600 / 0x1A00 (not from a fixed layout), latches
set-points at each SYNC and answers with TPDO1, runs the CiA 402 state machine
(:mod:`drivers.cia402.protocol`), and sends EMCY on faults.

Motor model, per SYNC (dt = time since the last SYNC, at most 50 ms): the shaft follows the
set-point at most ``0x607F`` counts/s (speed limit); the following error is set-point − actual;
beyond ``0x6065`` for longer than ``0x6066`` ms it is a fault (EMCY 0x8611, statusword bit 13).
Fault injection (:meth:`SimDrive.inject`): ``emcy`` (an EMCY with the given code, drive to
FAULT), ``heartbeat`` (the heartbeat producer stops, the node otherwise runs), ``silent`` (the
node stops answering anything), ``jam`` (the shaft stops moving: a following-error fault as
soon as the set-point moves away).
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Callable

import canopen

from drivers.cia402.od import make_object_dictionary
from drivers.cia402.protocol import (
    CW,
    EMCY_FOLLOWING_ERROR,
    MODE_CSP,
    MODE_HOMING,
    MODE_IP,
    SW,
    State,
    cob_rpdo1,
    cob_tpdo1,
    statusword_for,
)

__all__ = ["FAULTS", "SimDrive"]

log = logging.getLogger(__name__)

FAULTS = ("emcy", "heartbeat", "silent", "jam")
_FMT = {8: "b", 16: "h", 32: "i"}
_UFMT = {8: "B", 16: "H", 32: "I"}
_SIGNED = {0x6060, 0x6061, 0x6064, 0x6077, 0x607A, 0x607C, 0x60C1, 0x60F4}


class SimDrive:
    """One simulated drive at ``node_id`` on ``network`` (a connected ``canopen.Network``)."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        position_counts: int = 0,
        send_tpdo: Callable[[int, bytes], None] | None = None,
    ) -> None:
        """``send_tpdo(cob_id, data)`` replaces sending each TPDO at once (the rig batches the
        drives' answers to one SYNC into one datagram)."""
        self.node_id = node_id
        self.node = canopen.LocalNode(node_id, make_object_dictionary(node_id))
        network.add_node(self.node)
        self.network = network
        self._send_tpdo = send_tpdo
        self.state = State.SWITCH_ON_DISABLED
        self.actual = float(position_counts)  # shaft position, counts (float: sub-count motion)
        self.demand = float(position_counts)
        self.offset = 0  # homing: reported = shaft + offset
        self.controlword = 0
        self.target = 0
        self.torque_permille = 0  # set by the simulated testbed from the tendon tension
        self.error_code = 0
        self.following_error_flag = False
        self._fe_s = 0.0
        self._last_sync: float | None = None
        self._prev_cw = 0
        self._homed = False
        self._rx: list[tuple[int, int, int]] = []  # RPDO1 mapping: (index, sub, bits)
        self._tx: list[tuple[int, int, int]] = []
        self._rx_cob = cob_rpdo1(node_id)
        self._tx_cob = cob_tpdo1(node_id)
        self._pending: bytes | None = None
        self._tx_enabled = False
        self.jammed = False
        self.silent = False
        self.rpdo_count = 0
        self.sync_count = 0
        self.lock = threading.Lock()
        network.subscribe(0x000, self._on_nmt)
        network.subscribe(0x080, self._on_sync)
        network.subscribe(self._rx_cob, self._on_rpdo)
        self._od_cache: dict[tuple[int, int], int] = {}
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self.node.nmt.send_command(0x00)  # boot-up message; enters PRE-OPERATIONAL

    # --- object dictionary --------------------------------------------------------------------
    def _on_write(self, index: int, subindex: int, **_: object) -> None:
        self._od_cache.pop((index, subindex), None)

    def _raw(self, index: int, sub: int, default: int = 0) -> int:
        """An object's value as an int (cached per SYNC-path lookup; an SDO write clears it)."""
        cached = self._od_cache.get((index, sub))
        if cached is None:
            cached = self._od_cache[(index, sub)] = self._read_raw(index, sub, default)
        return cached

    def _read_raw(self, index: int, sub: int, default: int) -> int:
        data = self.node.data_store.get(index, {}).get(sub)
        if data is None:
            obj = self.node.object_dictionary[index]
            var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]
            return int(var.default if var.default is not None else default)
        fmt = {1: "B", 2: "H", 4: "I"}[len(data)]
        value = struct.unpack("<" + fmt, data)[0]
        if index in _SIGNED and value >= 1 << (8 * len(data) - 1):
            value -= 1 << (8 * len(data))
        return int(value)

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        """Live values for SDO uploads of the process data."""
        live = {
            0x6041: self.statusword,
            0x6064: self.position,
            0x6077: self.torque_permille,
            0x60F4: round(self.demand - self.actual),
            0x603F: self.error_code,
            0x6061: self._raw(0x6060, 0),
        }
        return live.get(index) if subindex == 0 else None

    def _mapping(self, index: int) -> list[tuple[int, int, int]]:
        n = self._raw(index, 0)
        out = []
        for i in range(1, n + 1):
            entry = self._raw(index, i)
            out.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
        return out

    # --- bus handlers (the network's notifier thread) -----------------------------------------
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state == "OPERATIONAL":
            self._rx = self._mapping(0x1600)
            self._tx = self._mapping(0x1A00)
            self._rx_cob = self._raw(0x1400, 1) & 0x7FF
            self._tx_cob = self._raw(0x1800, 1) & 0x7FF
            self._tx_enabled = not self._raw(0x1800, 1) & 0x8000_0000
            self.network.unsubscribe(cob_rpdo1(self.node_id), self._on_rpdo)
            self.network.subscribe(self._rx_cob, self._on_rpdo)

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        self._pending = bytes(data)  # synchronous RPDO: applied at the next SYNC
        self.rpdo_count += 1

    def _apply_rpdo(self, data: bytes) -> None:
        offset = 0
        for index, _sub, bits in self._rx:
            n = bits // 8
            chunk = data[offset : offset + n]
            offset += n
            if len(chunk) < n:
                return  # short RPDO: ignored, as a drive does (length mismatch)
            fmt = _FMT[bits] if index in _SIGNED else _UFMT[bits]
            value = struct.unpack("<" + fmt, chunk)[0]
            if index == 0x6040:
                self.controlword = value
            elif index in (0x607A, 0x60C1):
                self.target = value

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        now = time.monotonic()
        dt = 0.0 if self._last_sync is None else min(0.05, now - self._last_sync)
        self._last_sync = now
        self.sync_count += 1
        with self.lock:
            if self._pending is not None:
                self._apply_rpdo(self._pending)
                self._pending = None
            self._state_machine()
            self._move(dt)
            payload = self._tpdo()
        if self._tx_enabled:
            if self._send_tpdo is not None:
                self._send_tpdo(self._tx_cob, payload)
            else:
                self.network.send_message(self._tx_cob, payload)

    # --- drive behaviour ----------------------------------------------------------------------
    @property
    def position(self) -> int:
        return round(self.actual) + self.offset

    @property
    def statusword(self) -> int:
        extra = 0
        mode = self._raw(0x6060, 0)
        window = self._raw(0x6067, 0)
        if abs(self.demand - self.actual) <= window:
            extra |= SW.TARGET_REACHED
        if self.state is State.OPERATION_ENABLED and mode in (MODE_CSP, MODE_IP):
            extra |= SW.OP_MODE_12
        if mode == MODE_HOMING and self._homed:
            extra |= SW.OP_MODE_12 | SW.TARGET_REACHED
        if self.following_error_flag:
            extra |= SW.FOLLOWING_ERROR
        return statusword_for(self.state, extra)

    def _state_machine(self) -> None:
        cw, prev = self.controlword, self._prev_cw
        self._prev_cw = cw
        st = self.state
        if st in (State.FAULT, State.FAULT_REACTION):
            if cw & CW.FAULT_RESET and not prev & CW.FAULT_RESET:
                self.state = State.SWITCH_ON_DISABLED
                self.error_code = 0
                self.following_error_flag = False
                self._fe_s = 0.0
                self.node.emcy.reset()
            return
        if cw & CW.FAULT_RESET:
            return
        if not cw & 0x02:  # disable voltage
            new = State.SWITCH_ON_DISABLED
        elif cw & 0x06 == 0x02:  # quick stop
            new = State.QUICK_STOP if st is State.OPERATION_ENABLED else State.SWITCH_ON_DISABLED
        elif cw & 0x07 == 0x06:  # shutdown
            new = State.READY_TO_SWITCH_ON if st is not State.QUICK_STOP else st
        elif cw & 0x0F == 0x07:  # switch on / disable operation
            new = (
                State.SWITCHED_ON
                if st in (State.READY_TO_SWITCH_ON, State.OPERATION_ENABLED, State.SWITCHED_ON)
                else st
            )
        elif cw & 0x0F == 0x0F:  # enable operation
            new = (
                State.OPERATION_ENABLED
                if st in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED)
                else st
            )
        else:
            new = st
        if new is State.OPERATION_ENABLED and st is not State.OPERATION_ENABLED:
            self.demand = self.actual  # no jump on enabling
            self._fe_s = 0.0
            self._homed = False
        self.state = new

    def _move(self, dt: float) -> None:
        mode = self._raw(0x6060, 0)
        if self.state is not State.OPERATION_ENABLED:
            self.demand = self.actual
            return
        if mode == MODE_HOMING:
            if self.controlword & CW.BIT4 and not self._homed:
                # methods 35 / 37: the present position is the home position (0x607C)
                self.offset = self._raw(0x607C, 0) - round(self.actual)
                self._homed = True
            self.demand = self.actual
            return
        if mode == MODE_IP and not self.controlword & CW.BIT4:
            return
        if mode in (MODE_CSP, MODE_IP):
            self.demand = float(self.target - self.offset)
        if not self.jammed:
            vmax = self._raw(0x607F, 0) * dt
            step = self.demand - self.actual
            self.actual += max(-vmax, min(vmax, step))
        window = self._raw(0x6065, 0)
        if abs(self.demand - self.actual) > window:
            self._fe_s += dt
            if self._fe_s * 1000.0 > self._raw(0x6066, 0):
                self.following_error_flag = True
                self._to_fault(EMCY_FOLLOWING_ERROR)
        else:
            self._fe_s = 0.0

    def _to_fault(self, code: int) -> None:
        self.state = State.FAULT
        self.error_code = code
        self.node.emcy.send(code, 0x01 if code != EMCY_FOLLOWING_ERROR else 0x21)
        log.info("sim drive %d: fault 0x%04X", self.node_id, code)

    def _tpdo(self) -> bytes:
        values = {
            0x6041: self.statusword,
            0x6064: self.position,
            0x6077: self.torque_permille,
            0x60F4: round(self.demand - self.actual),
            0x6061: self._raw(0x6060, 0),
        }
        out = b""
        for index, _sub, bits in self._tx:
            fmt = _FMT[bits] if index in _SIGNED else _UFMT[bits]
            out += struct.pack("<" + fmt, values.get(index, 0))
        return out

    # --- fault injection ----------------------------------------------------------------------
    def inject(self, fault: str, code: int = 0x2310) -> None:
        """Inject one of :data:`FAULTS` (see module doc)."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        with self.lock:
            if fault == "emcy":
                self._to_fault(code)
            elif fault == "heartbeat":
                self.node.nmt.stop_heartbeat()  # type: ignore[no-untyped-call]
            elif fault == "silent":
                self.silent = True
                self.node.nmt.stop_heartbeat()  # type: ignore[no-untyped-call]
            elif fault == "jam":
                self.jammed = True

    def clear_injection(self) -> None:
        with self.lock:
            self.jammed = False
            self.silent = False
            hb = self._raw(0x1017, 0)
            if hb:
                self.node.nmt.start_heartbeat(hb)

    def stop(self) -> None:
        self.node.nmt.stop_heartbeat()  # type: ignore[no-untyped-call]
