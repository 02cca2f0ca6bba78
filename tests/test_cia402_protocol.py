"""CiA 402 / CANopen on the wire, byte by byte (canopen's test_sdo.py style): the state
machine's statuswords, PDO payloads, EMCY, and every frame of the master's start-up, a tick
(RPDO + SYNC → TPDO), a fault (EMCY) and the heartbeat, recorded off a python-can bus."""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import can
import canopen
import pytest

from drivers.canbus import FRAME, UdpPairBus, decode_frame, encode_frame
from drivers.cia402.master import DriveNetwork
from drivers.cia402.protocol import (
    CW,
    State,
    controlword_towards,
    decode_emcy,
    decode_state,
    decode_tpdo1,
    emcy_text,
    encode_rpdo1,
)
from drivers.cia402.sim_drive import SimDrive
from drivers.config import AxisSettings, CanSettings
from drivers.errors import DeviceFaultError

# Statuswords as CiA 402 Table 30 defines them (bit 9 "remote" and bit 4 "voltage enabled"
# set as a drive under fieldbus control reports them).
STATUSWORDS = [
    (0x0000, State.NOT_READY),
    (0x0250, State.SWITCH_ON_DISABLED),
    (0x0231, State.READY_TO_SWITCH_ON),
    (0x0233, State.SWITCHED_ON),
    (0x0237, State.OPERATION_ENABLED),
    (0x1637, State.OPERATION_ENABLED),  # + target reached, target followed
    (0x0217, State.QUICK_STOP),
    (0x021F, State.FAULT_REACTION),
    (0x0218, State.FAULT),
    (0x2218, State.FAULT),  # + following error
]


@pytest.mark.parametrize(("sw", "state"), STATUSWORDS)
def test_statusword_decodes_to_the_cia402_state(sw: Any, state: Any) -> None:
    assert decode_state(sw) is state


def test_controlwords_walk_to_operation_enabled_as_the_standard_says() -> None:
    walk = [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON]
    cws = [controlword_towards(s, State.OPERATION_ENABLED) for s in walk]
    assert cws == [0x0006, 0x0007, 0x000F]  # shutdown, switch on, enable operation
    assert controlword_towards(State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED) == 0x0000
    assert int(CW.FAULT_RESET) == 0x0080


def test_pdo_and_emcy_payloads() -> None:
    assert encode_rpdo1(0x000F, 2151).hex() == "0f0067080000"
    assert encode_rpdo1(0x000F, -1).hex() == "0f00ffffffff"
    assert decode_tpdo1(bytes.fromhex("3712 67080000 f4ff".replace(" ", ""))) == (0x1237, 2151, -12)
    with pytest.raises(ValueError, match="8 bytes"):
        decode_tpdo1(b"\x37\x12")
    assert decode_emcy(bytes.fromhex("1123210000000000")) == (0x2311, 0x21, b"\0" * 5)
    assert emcy_text(0x8611) == "EMCY 0x8611 following error"
    assert emcy_text(0x4210) == "EMCY 0x4210 temperature"


def test_axis_units_follow_the_spool_and_lead_screw() -> None:
    ax = AxisSettings("t", 1)  # 2048 counts/rev, 33:1, spool radius 5 mm
    assert ax.counts_per_mm == pytest.approx(2048 * 33 / (2 * math.pi * 5.0))
    assert ax.to_counts(1.0) == 2151 and ax.to_mm(2151) == pytest.approx(1.0, abs=1e-3)
    flipped = AxisSettings("t", 1, direction=-1)
    assert flipped.to_counts(1.0) == -2151 and flipped.to_mm(-2151) == pytest.approx(1.0, abs=1e-3)
    stage = AxisSettings("s", 5, role="insertion", lead_mm=2.0)
    assert stage.counts_per_mm == pytest.approx(2048 * 33 / 2.0)
    # torque ‰ of the rated 10 mN·m at the motor, ×33 at the spool, over 5 mm → tension in N
    assert ax.torque_to_tension_N(100) == pytest.approx(0.1 * 10 * 33 / 5.0)
    assert ax.tension_to_torque(6.6) == 100


class Recorder(can.Listener):
    def __init__(self) -> None:
        self.frames: list[tuple[int, str]] = []

    def on_message_received(self, msg: Any) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data).hex()))


@pytest.fixture
def one_drive() -> Any:
    """Master and one simulated drive (node 1) on a private virtual bus, every frame recorded."""
    channel = f"proto-{time.monotonic_ns()}"
    tap = can.Bus(interface="virtual", channel=channel)
    rec = Recorder()
    notifier = can.Notifier(tap, [rec], timeout=0.05)
    sim_net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    sim_net.NOTIFIER_CYCLE = 0.05
    sim_net.connect()
    drive = SimDrive(sim_net, 1)
    time.sleep(0.05)
    axis = AxisSettings("tendon0", 1)
    net = DriveNetwork(can.Bus(interface="virtual", channel=channel), [axis], CanSettings())
    yield net, drive, rec
    net.close()
    drive.stop()
    sim_net.disconnect()
    notifier.stop()
    tap.shutdown()


# The master's start-up for node 1 with the default axis (2151.27 counts/mm): NMT, SDO (client
# request 0x601 / server response 0x581, expedited, size indicated), PDO mapping, NMT start.
def sdo_write(index: Any, sub: Any, value: Any, size: Any) -> Any:
    ccs = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    req = bytes([ccs, index & 0xFF, index >> 8, sub]) + value.to_bytes(size, "little").ljust(
        4, b"\0"
    )
    res = bytes([0x60, index & 0xFF, index >> 8, sub, 0, 0, 0, 0])
    return [(0x601, req.hex()), (0x581, res.hex())]


EXPECTED_STARTUP = [
    (0x000, "8001"),  # NMT enter pre-operational, node 1
    (0x601, "4000100000000000"),  # SDO upload 0x1000 …
    (0x581, "4300100092010200"),  # … device type 0x00020192 (CiA 402 servo)
    *sdo_write(0x1017, 0, 50, 2),  # heartbeat 50 ms
    *sdo_write(0x6060, 0, 8, 1),  # cyclic synchronous position
    *sdo_write(0x6065, 0, 2151, 4),  # following error window: 1 mm
    *sdo_write(0x6066, 0, 10, 2),  # following error time-out: 10 ms
    *sdo_write(0x6067, 0, 22, 4),  # position window: 0.01 mm
    *sdo_write(0x607F, 0, 86051, 4),  # speed limit: 40 mm/s
    *sdo_write(0x6076, 0, 10, 4),  # rated torque 10 mN·m
    *sdo_write(0x1400, 1, 0x8000_0201, 4),  # RPDO1 off while mapping
    *sdo_write(0x1600, 0, 0, 1),
    *sdo_write(0x1600, 1, 0x6040_0010, 4),  # controlword, 16 bit
    *sdo_write(0x1600, 2, 0x607A_0020, 4),  # target position, 32 bit
    *sdo_write(0x1600, 0, 2, 1),
    *sdo_write(0x1400, 2, 1, 1),  # synchronous, every SYNC
    *sdo_write(0x1400, 1, 0x0000_0201, 4),
    *sdo_write(0x1800, 1, 0x8000_0181, 4),  # TPDO1 off while mapping
    *sdo_write(0x1A00, 0, 0, 1),
    *sdo_write(0x1A00, 1, 0x6041_0010, 4),  # statusword
    *sdo_write(0x1A00, 2, 0x6064_0020, 4),  # position actual
    *sdo_write(0x1A00, 3, 0x6077_0010, 4),  # torque actual
    *sdo_write(0x1A00, 0, 3, 1),
    *sdo_write(0x1800, 2, 1, 1),
    *sdo_write(0x1800, 1, 0x0000_0181, 4),
    (0x000, "0101"),  # NMT start remote node 1
]


def without_heartbeats(frames: Any) -> Any:
    return [f for f in frames if f[0] != 0x701]


def test_startup_frames_byte_by_byte(one_drive: Any) -> None:
    net, _drive, rec = one_drive
    rec.frames.clear()
    net.configure()
    time.sleep(0.02)
    frames = without_heartbeats(rec.frames)
    n = len(EXPECTED_STARTUP)
    assert frames[:n] == EXPECTED_STARTUP
    # then one SYNC-driven exchange: RPDO1 (controlword 0, target = actual 0), SYNC, TPDO1
    assert frames[n : n + 2] == [(0x201, "000000000000"), (0x080, "")]
    # statusword 0x0640: switch on disabled (0x40), remote (bit 9), target reached (bit 10)
    assert frames[n + 2] == (0x181, "4006000000000000")  # … position 0, torque 0


def test_tick_fault_and_heartbeat_frames(one_drive: Any) -> None:
    net, drive, rec = one_drive
    net.configure()
    net.enable()
    time.sleep(0.06)  # at least one heartbeat
    assert (0x701, "05") in rec.frames  # heartbeat: operational
    rec.frames.clear()
    net.stage([0], [1.0])  # every axis staged: RPDOs + SYNC go out; 1 mm = 2151 counts
    time.sleep(0.02)
    frames = without_heartbeats(rec.frames)
    assert frames[0] == (0x201, "0f0067080000")  # enable operation, target 2151
    assert frames[1] == (0x080, "")  # SYNC without counter
    cob, data = frames[2]
    sw, pos, _torque = decode_tpdo1(bytes.fromhex(data))
    assert cob == 0x181 and decode_state(sw) is State.OPERATION_ENABLED
    assert 0 < pos <= 2151  # moving toward the target at ≤ 40 mm/s
    rec.frames.clear()
    drive.inject("emcy", 0x2310)
    time.sleep(0.02)
    assert (0x081, "1023010000000000") in rec.frames  # EMCY: over-current, register 0x01
    with pytest.raises(
        DeviceFaultError, match=r"tendon0: EMCY 0x2310 continuous over-current"
    ) as e:
        net.feedback()
    assert (e.value.device, e.value.code, e.value.emcy_code) == ("tendon0", "emcy", 0x2310)
    before = len(without_heartbeats(rec.frames))
    with pytest.raises(DeviceFaultError) as again:
        net.stage([0], [2.0])
    assert (again.value.device, again.value.code) == ("tendon0", "emcy")
    time.sleep(0.01)
    assert len(without_heartbeats(rec.frames)) == before  # no set-point left in fault
    # fault reset: controlword 0 then 0x80 (rising edge), each with a SYNC
    rec.frames.clear()
    net.reset_faults()
    time.sleep(0.02)  # the recorder is a listener thread: its last frames may still be coming
    frames = [f for f in without_heartbeats(rec.frames) if f[0] == 0x201]
    assert frames[0][1][:4] == "0000" and frames[1][1][:4] == "8000"
    assert (0x081, "0000000000000000") in rec.frames  # EMCY "error reset"


def test_udp_pair_frames_are_as_documented() -> None:
    msg = can.Message(
        arbitration_id=0x181, data=bytes.fromhex("3712670800000000"), is_extended_id=False
    )
    raw = encode_frame(msg, stamp_ns=1_000)
    assert FRAME.size == 28
    assert raw.hex() == "5443414e0100080081010000e8030000000000003712670800000000"
    back = decode_frame(raw)
    assert back is not None
    assert back.arbitration_id == 0x181 and bytes(back.data) == bytes(msg.data)
    assert back is not None
    assert back.dlc == 8 and not back.is_extended_id
    ext = encode_frame(can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True), 0)
    back_ext = decode_frame(ext)
    assert back_ext is not None
    assert ext[5] == 0x01 and back_ext.is_extended_id
    for bad in (b"", raw[:-1], b"XCAN" + raw[4:], raw[:4] + b"\x02" + raw[5:]):
        with pytest.raises(ValueError):
            decode_frame(bad)


def test_udp_pair_bus_carries_frames_both_ways_and_counts_junk() -> None:
    a = UdpPairBus()
    b = UdpPairBus(peer_port=a.address[1])
    try:
        assert a.wait_for_peer(2.0)
        b.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
        got_b = b.recv(1.0)
        assert got_b is not None
        assert got_b.arbitration_id == 0x181 and bytes(got_b.data) == b"\x01\x02"
        import socket

        b._sock.sendto(b"junk", a.address)  # junk from the peer: malformed
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        emcy = can.Message(
            arbitration_id=0x81, data=b"\x10\x23\x01\0\0\0\0\0", is_extended_id=False
        )
        s.sendto(encode_frame(emcy), a.address)  # a spoofed EMCY from a stranger: foreign
        s.close()
        got_a = a.recv(1.0)
        assert got_a is not None
        assert got_a.arbitration_id == 0x80 and got_a.dlc == 0
        assert a.recv(0.3) is None and a.malformed == 1 and a.foreign == 1
    finally:
        a.shutdown()
        b.shutdown()


def test_udp_pair_bus_waiting_for_a_known_peer_ignores_anyone_else() -> None:
    import socket

    from drivers.canbus.udp_bus import FRAME, MAGIC

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    a = UdpPairBus(expect_peer_port=peer.getsockname()[1])
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        hello = FRAME.pack(MAGIC, 1, 0x80, 0, 0, 0, b"\0" * 8)
        stranger.sendto(hello, a.address)  # first to say hello, but not the expected peer
        assert not a.wait_for_peer(0.3) and a.foreign == 1
        peer.sendto(hello, a.address)
        assert a.wait_for_peer(2.0) and a.peer == peer.getsockname()
    finally:
        a.shutdown()
        peer.close()
        stranger.close()


def test_the_pdo_codec_is_canopens_pdomap_byte_for_byte() -> None:
    """RPDO1 and TPDO1 as canopen's PdoMap encodes and decodes them (the mapping the master
    configures): the same bytes as drivers/cia402/protocol.py's struct codec, over the range."""
    from drivers.cia402.protocol import decode_tpdo1, encode_rpdo1
    from lab.bench_pdo import canopen_pdo_maps

    bus, peer, rp, tp = canopen_pdo_maps()
    try:
        for cw, target in (
            (0x0F, 0),
            (0x1F, -1),
            (0x80, 2**31 - 1),
            (0x06, -(2**31)),
            (0x0F, 123456),
        ):
            rp.map[0].raw, rp.map[1].raw = cw, target
            assert bytes(rp.data) == encode_rpdo1(cw, target), (cw, target)
        for sw, pos, torque in (
            (0x0237, 0, 0),
            (0x0008, -(2**31), -1000),
            (0x1637, 2**31 - 1, 32767),
        ):
            frame = struct.pack("<Hih", sw, pos, torque)
            tp.on_message(tp.cob_id, frame, 0.0)
            assert (tp.map[0].raw, tp.map[1].raw, tp.map[2].raw) == decode_tpdo1(frame)
    finally:
        bus.shutdown()
        peer.shutdown()
