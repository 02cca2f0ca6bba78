"""The CANopen master for Tendril's CiA 402 position drives (python-can + canopen).

One :class:`DriveNetwork` per bus. Start-up (:meth:`DriveNetwork.configure`), by SDO on each
node in pre-operational: check the device type is a CiA 402 drive, write the heartbeat time,
mode of operation, following-error window and time-out, position window, speed limit and rated
torque, then map the PDOs (disable → clear → map → set count → transmission type 1 → enable)::

    RPDO1 0x200+id  controlword 0x6040 (u16) | target position 0x607A (i32)      [6 bytes]
                    (interpolated position mode: 0x60C1:01 instead of 0x607A)
    TPDO1 0x180+id  statusword 0x6041 (u16) | position actual 0x6064 (i32)
                    | torque actual 0x6077 (i16, ‰ of rated torque)             [8 bytes]

then NMT *start remote node*. Each tick the roles stage their axes' set-points
(:meth:`DriveNetwork.stage`); once every axis has one, one RPDO1 per drive goes out, then one
SYNC (0x080, no data), raising :class:`DeviceFaultError` (and sending nothing) if a drive is
in fault. The drives latch the set-points at the
SYNC and answer with TPDO1. :meth:`DriveNetwork.feedback` takes the newest TPDO1 of each drive
and raises :class:`DeviceFaultError` naming the drive if it is in fault: an EMCY (0x080+id), a
statusword with the fault bit, a heartbeat (0x700+id) older than ``heartbeat_timeout_ms``, an
NMT state other than operational, or a SYNC unanswered for ``feedback_timeout_ms`` with at
least 3 SYNCs sent since.

Neither check blames a drive for a stall of the master itself. Heartbeats: a gap between two
supervision calls longer than one heartbeat period (``heartbeat_ms``) is time the master was
away (its CPU taken: a hypervisor was measured taking a vCPU for 100 ms); that excess is not
counted in a heartbeat's age, because the heartbeats sent meanwhile wait unread in the bus's
receive queue until the master runs again. Seen before the fix: five heartbeats arriving 77–93
ms after they were sent, all at once, and the loop, which runs before the receiver, faulting
on them. Feedback: the oldest unanswered SYNC and the 3-SYNC rule; a gap between supervision
calls longer than half ``feedback_timeout_ms`` restarts that clock (a drive is blamed only for
SYNCs sent after the master came back). Seen before: the master's receive path held for 300
ms, and the first two ticks after it faulting on the answers still queued.
Once faulted, no set-point goes out until :meth:`DriveNetwork.reset_faults`.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Sequence

import can
import canopen

from drivers.base import Device
from drivers.cia402.od import DEVICE_TYPE_402_SERVO, make_object_dictionary
from drivers.cia402.protocol import (
    CW,
    MODE_CSP,
    MODE_HOMING,
    MODE_IP,
    SW,
    DriveFault,
    DriveFaultKind,
    NmtState,
    State,
    cob_emcy,
    cob_heartbeat,
    cob_rpdo1,
    cob_tpdo1,
    controlword_towards,
    decode_emcy,
    decode_state,
    decode_tpdo1,
    emcy_text,
    encode_rpdo1,
)
from drivers.config import AxisSettings, CanSettings
from drivers.errors import DeviceFaultError, DriverError
from drivers.types import AxisFeedback

__all__ = ["AxisFeedback", "DriveNetwork"]

log = logging.getLogger(__name__)


def nmt_label(ax: _Axis) -> str:
    """An axis's NMT state for people: ``OPERATIONAL``, ``0x12`` (undefined), ``none``."""
    if ax.nmt is not None:
        return ax.nmt.label
    return f"0x{ax.nmt_raw:02X}" if ax.nmt_raw is not None else "none"


class _Axis:
    def __init__(self, settings: AxisSettings) -> None:
        self.s = settings
        self.statusword = 0
        self.position_counts = 0
        self.torque = 0
        self.tpdo_ns = 0
        self.tpdo_count = 0
        self.heartbeat_ns = 0
        self.heartbeat_away_ns = 0  # the network's away_ns when that heartbeat arrived
        #: the NMT state of the newest heartbeat (None: none yet, or a value CiA 301 lacks)
        self.nmt: NmtState | None = None
        #: its byte as received (None: no heartbeat since the start)
        self.nmt_raw: int | None = None
        self.fault: DriveFault | None = None
        self.target_counts = 0


class DriveNetwork(Device):
    """The drives on one python-can bus. ``bus`` is owned (shut down on close)."""

    def __init__(
        self,
        bus: can.BusABC,
        axes: Sequence[AxisSettings],
        settings: CanSettings | None = None,
        name: str = "drives",
    ) -> None:
        super().__init__(name)
        self.settings = settings or CanSettings()
        self.mode = MODE_CSP if self.settings.operation_mode == "csp" else MODE_IP
        self.axes = [_Axis(a) for a in axes]
        self._views: list[object] = []  # the roles' views on this network (attach)
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.1  # prompt shutdown
        self.network.connect()
        self.nodes: dict[int, canopen.RemoteNode] = {}
        self._cw = int(CW.DISABLE_VOLTAGE)  # the controlword sent with every set-point
        self.sync_count = 0
        self._tpdo_at_sync: dict[int, int] = {}
        self._missed: dict[int, int] = {}
        self._staged: dict[int, int] = {}
        self._waiting_since: dict[int, int] = {}
        self.checked_ns = 0  # when the last supervision call (fault()) ran (monotonic ns)
        self.away_ns = 0  # total time the master was away: gaps between calls beyond heartbeat_ms
        # the last calls' (checked_ns, away_ns after it), oldest first: a frame that arrived
        # before a call but was read after it (the receive path had no CPU) is placed by its
        # own time (_arrival). A tuple replaced whole: the receive thread reads it as it is.
        self._checks: tuple[tuple[int, int], ...] = ()
        # before the subscriptions: a frame can arrive as soon as the first is made
        self._by_id = {ax.s.node_id: ax for ax in self.axes}
        for ax in self.axes:
            nid = ax.s.node_id
            node = canopen.RemoteNode(nid, make_object_dictionary(nid))
            node.sdo.RESPONSE_TIMEOUT = self.settings.sdo_timeout_s
            self.network.add_node(node)
            self.nodes[nid] = node
            self.network.subscribe(cob_tpdo1(nid), self._on_tpdo)
            self.network.subscribe(cob_emcy(nid), self._on_emcy)
            self.network.subscribe(cob_heartbeat(nid), self._on_heartbeat)

    # --- bus callbacks (notifier thread) ------------------------------------------------------
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        ax = self._by_id[can_id - 0x180]
        try:
            sw, pos, torque = decode_tpdo1(bytes(data))
        except ValueError as e:
            ax.fault = ax.fault or DriveFault(DriveFaultKind.MALFORMED, f"malformed TPDO1: {e}")
            return
        ax.statusword, ax.position_counts, ax.torque = sw, pos, torque
        ax.tpdo_ns = time.monotonic_ns()
        ax.tpdo_count += 1
        if sw & SW.FAULT and ax.fault is None:
            reason = "following error" if sw & SW.FOLLOWING_ERROR else "statusword reports fault"
            ax.fault = DriveFault(
                DriveFaultKind.STATUSWORD, f"drive fault ({reason}, statusword 0x{sw:04X})"
            )

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        ax = self._by_id[can_id - 0x80]
        code, register, _ = decode_emcy(bytes(data))
        if code == 0:
            return  # "error reset / no error"
        text = f"{emcy_text(code)} (error register 0x{register:02X})"
        if ax.fault is None or ax.fault.kind is not DriveFaultKind.EMCY:  # the first EMCY stays
            ax.fault = DriveFault(DriveFaultKind.EMCY, text, code)
        log.warning("%s: %s", ax.s.name, text)

    def _arrival(self, timestamp: float) -> tuple[int, int]:
        """(when a frame arrived on the bus, monotonic ns; the master's away time as it stood
        then). By the frame's own stamp (python-can's, wall clock: the kernel's on SocketCAN,
        the sender's on the virtual bus), not by when the receive path read it: a heartbeat
        that waited in the queue while the master had no CPU is as old as it is, and the
        master's absence before it is not counted after it (it once was, when the queue was
        read after the master's next check: the drive's loss found late or unexplained). No
        stamp, or one that is not plausible (ahead, or older than 10 s): read now."""
        now = time.monotonic_ns()
        lag_ns = int((time.time() - timestamp) * 1e9) if timestamp else -1
        at = now - lag_ns if 0 <= lag_ns <= 10_000_000_000 else now
        checks = self._checks
        if not checks:
            return at, self.away_ns
        if at < checks[0][0]:
            return checks[0]  # older than the calls kept: as at the oldest of them
        # the gap around it: a gap's first heartbeat_ms is no absence, the rest is; the part of
        # that before the frame is the away time as it stood then
        k = max(i for i, (t, _) in enumerate(checks) if t <= at)
        prev_ns, away_ns = checks[k]
        accrued = max(0, at - prev_ns - self.settings.heartbeat_ms * 1_000_000)
        if k + 1 < len(checks):
            accrued = min(accrued, checks[k + 1][1] - away_ns)
        return at, away_ns + accrued

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        ax = self._by_id[can_id - 0x700]
        at_ns, away_ns = self._arrival(timestamp)
        if at_ns >= ax.heartbeat_ns:  # the newest heartbeat counts (frames come in order)
            ax.heartbeat_ns, ax.heartbeat_away_ns = at_ns, away_ns
        ax.nmt_raw = data[0] & 0x7F if data else None
        ax.nmt = NmtState.of(data[0]) if data else None

    # --- start-up -----------------------------------------------------------------------------
    def _sdo(self, ax: _Axis, index: int, sub: int, value: int, fmt: str) -> None:
        try:
            self.nodes[ax.s.node_id].sdo.download(index, sub, struct.pack(fmt, value))
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
            raise DeviceFaultError(
                ax.s.name, f"SDO write 0x{index:04X}:{sub:02X} failed: {e}"
            ) from e

    def _map_pdo(self, ax: _Axis, comm: int, mapping: int, cob: int, entries: list[int]) -> None:
        self._sdo(ax, comm, 1, cob | 0x8000_0000, "<I")  # disable while mapping
        self._sdo(ax, mapping, 0, 0, "<B")
        for i, entry in enumerate(entries, start=1):
            self._sdo(ax, mapping, i, entry, "<I")
        self._sdo(ax, mapping, 0, len(entries), "<B")
        self._sdo(ax, comm, 2, 1, "<B")  # synchronous, every SYNC
        self._sdo(ax, comm, 1, cob, "<I")  # enable

    def configure(self) -> None:
        """Pre-operational → SDO configuration and PDO mapping → operational (see module doc)."""
        self.check()
        s = self.settings
        for ax in self.axes:
            nid = ax.s.node_id
            node = self.nodes[nid]
            node.nmt.send_command(0x80)  # enter pre-operational
            try:
                device_type = struct.unpack("<I", node.sdo.upload(0x1000, 0)[:4])[0]
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                raise DeviceFaultError(ax.s.name, f"no answer from node {nid}: {e}") from e
            if device_type & 0xFFFF != DEVICE_TYPE_402_SERVO & 0xFFFF:
                raise DeviceFaultError(
                    ax.s.name,
                    f"node {nid} is not a CiA 402 drive (device type 0x{device_type:08X})",
                )
            cpm = ax.s.counts_per_mm
            self._sdo(ax, 0x1017, 0, s.heartbeat_ms, "<H")
            self._sdo(ax, 0x6060, 0, self.mode, "<b")
            self._sdo(ax, 0x6065, 0, max(1, round(ax.s.following_error_mm * cpm)), "<I")
            self._sdo(ax, 0x6066, 0, ax.s.following_error_timeout_ms, "<H")
            self._sdo(ax, 0x6067, 0, max(1, round(ax.s.position_window_mm * cpm)), "<I")
            self._sdo(ax, 0x607F, 0, max(1, round(ax.s.max_speed_mm_per_s * cpm)), "<I")
            self._sdo(ax, 0x6076, 0, round(ax.s.rated_torque_mNm), "<I")
            target = 0x607A0020 if self.mode == MODE_CSP else 0x60C10120
            self._map_pdo(ax, 0x1400, 0x1600, cob_rpdo1(nid), [0x60400010, target])
            self._map_pdo(ax, 0x1800, 0x1A00, cob_tpdo1(nid), [0x60410010, 0x60640020, 0x60770010])
        for ax in self.axes:
            self.nodes[ax.s.node_id].nmt.send_command(0x01)  # start remote node
        # The heartbeat (every heartbeat_ms) confirms each node is operational.
        deadline = time.monotonic() + 3 * s.heartbeat_timeout_ms / 1000.0
        for ax in self.axes:
            ax.nmt, ax.nmt_raw = None, None
        while not all(ax.nmt is NmtState.OPERATIONAL for ax in self.axes):
            if time.monotonic() > deadline:
                late = next(ax for ax in self.axes if ax.nmt is not NmtState.OPERATIONAL)
                raise DeviceFaultError(
                    late.s.name, f"did not report operational (heartbeat: {nmt_label(late)})"
                )
            time.sleep(0.001)
        # One SYNC so each drive reports where it stands before the first set-point.
        self._exchange(lambda ax: ax.position_counts, int(CW.DISABLE_VOLTAGE))
        for ax in self.axes:
            ax.target_counts = ax.position_counts

    # --- cyclic exchange ----------------------------------------------------------------------
    def _transmit(self, cw: int, targets: Sequence[int]) -> None:
        frames: list[tuple[int, bytes]] = []
        now = time.monotonic_ns()
        for ax, target in zip(self.axes, targets, strict=True):
            nid = ax.s.node_id
            ax.target_counts = target
            if nid in self._missed:  # did the previous SYNC get its TPDO1?
                answered = ax.tpdo_count != self._tpdo_at_sync.get(nid, -1)
                self._missed[nid] = 0 if answered else self._missed[nid] + 1
                if answered:  # this SYNC is the oldest one waiting for an answer
                    self._waiting_since[nid] = now
            self._tpdo_at_sync[nid] = ax.tpdo_count
            frames.append((cob_rpdo1(nid), encode_rpdo1(cw, target)))
        frames.append((0x080, b""))  # SYNC (no counter)
        batch = getattr(self.network.bus, "send_batch", None)
        if batch is not None:  # one system call for the tick's frames (UdpPairBus)
            batch([can.Message(arbitration_id=c, data=d, is_extended_id=False) for c, d in frames])
        else:
            for cob, data in frames:
                self.network.send_message(cob, data)
        self.sync_count += 1

    def _exchange(self, target_of, cw: int, timeout_s: float = 0.5) -> None:  # type: ignore[no-untyped-def]
        """One set-point + SYNC, then wait for every drive's TPDO1 (start-up and state changes)."""
        before = {ax.s.node_id: ax.tpdo_count for ax in self.axes}
        self._transmit(cw, [target_of(ax) for ax in self.axes])
        deadline = time.monotonic() + timeout_s
        while any(ax.tpdo_count == before[ax.s.node_id] for ax in self.axes):
            if time.monotonic() > deadline:
                silent = [ax.s.name for ax in self.axes if ax.tpdo_count == before[ax.s.node_id]]
                raise DeviceFaultError(silent[0], "no TPDO1 after SYNC (is the node operational?)")
            time.sleep(0.0005)

    def _drive_states(self, target: State, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self.network.check()
            states = [decode_state(ax.statusword) for ax in self.axes]
            if all(st is target for st in states):
                return
            if time.monotonic() > deadline:
                bad = [
                    (ax.s.name, st)
                    for ax, st in zip(self.axes, states, strict=True)
                    if st is not target
                ]
                raise DeviceFaultError(
                    bad[0][0], f"stuck in '{bad[0][1].value}' on the way to '{target.value}'"
                )
            # The set-point follows the drive's own position while it is not enabled.
            cws = {controlword_towards(st, target) for st in states}
            cw = max(cws) if target is State.OPERATION_ENABLED else int(CW.DISABLE_VOLTAGE)
            self._exchange(lambda ax: ax.position_counts, cw)

    def enable(self, timeout_s: float = 1.0) -> None:
        """Walk every drive to *operation enabled*, holding its present position."""
        self.check()
        self.raise_fault()
        for ax in self.axes:
            ax.target_counts = ax.position_counts
        self._drive_states(State.OPERATION_ENABLED, timeout_s)
        self._cw = int(CW.ENABLE_OPERATION) | (int(CW.BIT4) if self.mode == MODE_IP else 0)
        self._missed = {ax.s.node_id: 0 for ax in self.axes}
        self._waiting_since = {}

    def disable(self, timeout_s: float = 1.0) -> None:
        """Back to *switch on disabled* (power stage off). Safe in fault and after close."""
        self._cw = int(CW.DISABLE_VOLTAGE)
        if self.closed or self.network.bus is None:
            return
        try:
            self._drive_states(State.SWITCH_ON_DISABLED, timeout_s)
        except DeviceFaultError as e:
            # A drive in FAULT has its power stage off already; a drive already known to be
            # faulted (e.g. silent) cannot confirm: say so, but do not fail the shutdown.
            pending = [
                ax
                for ax in self.axes
                if decode_state(ax.statusword) not in (State.FAULT, State.SWITCH_ON_DISABLED)
                and ax.fault is None
            ]
            if pending:
                raise
            log.warning("drives: disable not confirmed by faulted drives (%s)", e)

    def reset_faults(self, timeout_s: float = 1.0) -> None:
        """Fault reset (controlword bit 7 rising edge) on every drive; clears the stored faults."""
        self.check()
        self._exchange(lambda ax: ax.position_counts, int(CW.DISABLE_VOLTAGE))
        self._exchange(lambda ax: ax.position_counts, int(CW.FAULT_RESET))
        for ax in self.axes:
            ax.fault = None
            ax.heartbeat_ns = max(ax.heartbeat_ns, time.monotonic_ns())
            ax.heartbeat_away_ns = self.away_ns
        self._drive_states(State.SWITCH_ON_DISABLED, timeout_s)

    def home(self, method: int = 37, timeout_s: float = 2.0) -> None:
        """Homing (mode 6) with ``method`` (37: the present position becomes the home offset,
        i.e. zero), then back to the cyclic mode. The drives must be disabled."""
        self.check()
        self.raise_fault()
        for ax in self.axes:
            self._sdo(ax, 0x607C, 0, 0, "<i")
            self._sdo(ax, 0x6098, 0, method, "<b")
            self._sdo(ax, 0x6060, 0, MODE_HOMING, "<b")
        try:
            self._drive_states(State.OPERATION_ENABLED, timeout_s)
            start = int(CW.ENABLE_OPERATION | CW.BIT4)
            deadline = time.monotonic() + timeout_s
            while not all(ax.statusword & SW.OP_MODE_12 for ax in self.axes):
                if time.monotonic() > deadline:
                    raise DeviceFaultError(self.axes[0].s.name, "homing did not complete")
                self._exchange(lambda ax: ax.position_counts, start)
                self.raise_fault()
        finally:
            self._cw = int(CW.DISABLE_VOLTAGE)
            self._drive_states(State.SWITCH_ON_DISABLED, timeout_s)
            for ax in self.axes:
                self._sdo(ax, 0x6060, 0, self.mode, "<b")
        for ax in self.axes:
            ax.target_counts = ax.position_counts

    def attach(self, view: object) -> None:
        """A role's view of this network (:class:`~drivers.cia402.roles.CanopenAxes`) opened on
        it: the network closes with the last view (:meth:`detach`)."""
        self._views.append(view)

    def detach(self, view: object) -> bool:
        """``view`` closed; True when it was the last (the caller closes the network)."""
        if view in self._views:
            self._views.remove(view)
        return not self._views

    def stage(self, indices: Sequence[int], targets_mm: Sequence[float]) -> None:
        """Set-points for some axes (a role's share); the tick's RPDOs and SYNC go out once
        every axis has one (axes not staged again keep their last target)."""
        self.check()
        self.raise_fault()
        if any(i in self._staged for i in indices):
            self._flush()
        for i, mm in zip(indices, targets_mm, strict=True):
            self._staged[i] = self.axes[i].s.to_counts(mm)
        if len(self._staged) == len(self.axes):
            self._flush()

    def flush(self) -> None:
        """Send the staged set-points (the others keep their last target) with the SYNC; a
        no-op with nothing staged."""
        if self._staged:
            self._flush()

    def _flush(self) -> None:
        targets = [self._staged.get(i, ax.target_counts) for i, ax in enumerate(self.axes)]
        self._staged.clear()
        self._transmit(self._cw, targets)

    # --- supervision --------------------------------------------------------------------------
    def fault(self) -> tuple[str, DriveFault] | None:
        """(drive name, its fault: kind and text) of the first drive in fault, else None.
        Checks the heartbeat age and the TPDO1 answers to the SYNCs sent since the last
        call."""
        now = time.monotonic_ns()
        period_ns = self.settings.heartbeat_ms * 1_000_000
        feedback_ns = self.settings.feedback_timeout_ms * 1e6
        gap_ns = now - self.checked_ns if self.checked_ns else 0
        if gap_ns > period_ns:
            self.away_ns += gap_ns - period_ns
        if gap_ns > feedback_ns / 2:
            # Away for half the feedback time-out: the answers to the SYNCs sent before may
            # wait unread in the receive queue. Each drive's clock restarts now; it must again
            # leave 3 SYNCs sent from here on unanswered for feedback_timeout_ms.
            for nid in self._waiting_since:
                self._waiting_since[nid] = now
                self._missed[nid] = 0
        self.checked_ns = now
        self._checks = (*self._checks[-15:], (now, self.away_ns))
        limit_ns = self.settings.heartbeat_timeout_ms * 1_000_000
        for ax in self.axes:
            away_ns = self.away_ns - ax.heartbeat_away_ns  # since that heartbeat arrived
            if ax.fault is None and ax.heartbeat_ns and now - ax.heartbeat_ns - away_ns > limit_ns:
                text = f"heartbeat lost (none for {(now - ax.heartbeat_ns) / 1e6:.0f} ms"
                text += f", {away_ns / 1e6:.0f} ms of it the master away)" if away_ns else ")"
                ax.fault = DriveFault(DriveFaultKind.HEARTBEAT, text)
            if ax.fault is None and ax.nmt_raw is not None and ax.nmt is not NmtState.OPERATIONAL:
                ax.fault = DriveFault(
                    DriveFaultKind.NMT, f"NMT state {nmt_label(ax)} (not operational)"
                )
            nid = ax.s.node_id
            waiting = ax.tpdo_count == self._tpdo_at_sync.get(nid, ax.tpdo_count)
            since = self._waiting_since.get(nid)
            # Time counts from the oldest unanswered SYNC, so a stall of the master itself
            # (no SYNC sent) is not blamed on the drive.
            unanswered = self._missed.get(nid, 0) + 1
            if (
                ax.fault is None
                and waiting
                and since is not None
                and unanswered >= 3  # a stall of this process sends few SYNCs; a dead drive many
                and now - since > feedback_ns
            ):
                ax.fault = DriveFault(
                    DriveFaultKind.FEEDBACK,
                    f"no TPDO1 for {(now - since) / 1e6:.0f} ms ({unanswered} SYNCs unanswered)",
                )
            if ax.fault is not None:
                return ax.s.name, ax.fault
        return None

    def raise_fault(self) -> None:
        try:
            self.network.check()
        except Exception as e:  # the notifier thread's failure, surfaced here
            raise DeviceFaultError("can bus", f"CAN notifier failed: {e!r}") from e
        found = self.fault()
        if found is not None:
            self._cw = int(CW.DISABLE_VOLTAGE)
            name, fault = found
            raise DeviceFaultError(name, fault.text, str(fault.kind), fault.emcy_code)

    def feedback(self, indices: Sequence[int] | None = None) -> list[AxisFeedback]:
        """The newest TPDO1 of the drives ``indices`` (default: all, in :attr:`axes` order);
        raises on a fault of any drive."""
        self.check()
        self.raise_fault()
        out = []
        for ax in self.axes if indices is None else [self.axes[i] for i in indices]:
            tension = ax.s.torque_to_tension_N(ax.torque) if ax.s.role == "tendon" else 0.0
            out.append(
                AxisFeedback(
                    ax.s.name,
                    decode_state(ax.statusword),
                    ax.statusword,
                    ax.s.to_mm(ax.position_counts),
                    tension,
                    ax.tpdo_ns,
                )
            )
        return out

    def _shutdown(self) -> None:
        try:
            if self.network.bus is not None and self._cw != int(CW.DISABLE_VOLTAGE):
                self._cw = int(CW.DISABLE_VOLTAGE)
                self._transmit(self._cw, [ax.position_counts for ax in self.axes])
        except (can.CanError, DriverError) as e:
            log.warning("drives: could not send disable on close: %s", e)
        finally:
            try:
                self.network.disconnect()
            except Exception as e:
                log.warning("drives: CAN notifier had failed: %r", e)
