"""``tendril bench pdo``: the drives' cyclic PDOs, Tendril's own struct codec
(``drivers/cia402/protocol.py``: ``encode_rpdo1`` / ``decode_tpdo1``) against canopen's
``PdoMap`` (the baseline: the mapping of RPDO1 and TPDO1 as the master configures it, values set
and read through the object dictionary's variables), per frame, on python-can's in-process
``virtual`` bus. Both give the same bytes (checked here and by ``tests/test_cia402_protocol.py``);
the question is what each costs a 1 kHz tick with five drives."""

from __future__ import annotations

import statistics
import struct
import time
from typing import Any

__all__ = ["bench_pdo", "canopen_pdo_maps"]


def canopen_pdo_maps(node_id: int = 1) -> tuple[Any, Any, Any, Any]:
    """A canopen ``RemoteNode`` on a virtual bus with RPDO1 (controlword, target position) and
    TPDO1 (statusword, position actual, torque actual) mapped as the master maps them: (bus,
    the other end, RPDO1, TPDO1)."""
    import can
    import canopen

    from drivers.cia402.od import make_object_dictionary
    from drivers.cia402.protocol import cob_rpdo1, cob_tpdo1

    channel = f"bench-pdo-{time.monotonic_ns()}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    net = canopen.Network(bus)
    node = canopen.RemoteNode(node_id, make_object_dictionary(node_id))
    net.add_node(node)
    rp, tp = node.rpdo[1], node.tpdo[1]
    rp.clear()
    rp.add_variable(0x6040)
    rp.add_variable(0x607A)
    rp.cob_id, rp.enabled = cob_rpdo1(node_id), True
    tp.clear()
    tp.add_variable(0x6041)
    tp.add_variable(0x6064)
    tp.add_variable(0x6077)
    tp.cob_id, tp.enabled = cob_tpdo1(node_id), True
    return bus, peer, rp, tp


def bench_pdo(frames: int = 20_000, repeats: int = 5) -> dict[str, Any]:
    """Per-frame µs (medians of ``repeats`` runs of ``frames``) of an RPDO1 encoded and sent,
    and of a TPDO1 decoded, Tendril's codec against canopen's ``PdoMap``; and what the
    difference costs a 1 kHz tick with five drives (µs)."""
    import can

    from drivers.cia402.protocol import cob_rpdo1, decode_tpdo1, encode_rpdo1

    if frames < 100 or repeats < 1:
        raise ValueError(f"frames must be >= 100 and repeats >= 1, got {frames}, {repeats}")
    bus, peer, rp, tp = canopen_pdo_maps()
    try:
        cob = cob_rpdo1(1)

        def ours_tx() -> float:
            t0 = time.perf_counter_ns()
            for k in range(frames):
                data = encode_rpdo1(0x0F, k)
                bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            return (time.perf_counter_ns() - t0) / frames / 1e3

        def canopen_tx() -> float:
            t0 = time.perf_counter_ns()
            for k in range(frames):
                rp.map[0].raw = 0x0F
                rp.map[1].raw = k
                rp.transmit()
            return (time.perf_counter_ns() - t0) / frames / 1e3

        frame = struct.pack("<Hih", 0x0237, -12345, 250)

        def ours_rx() -> float:
            t0 = time.perf_counter_ns()
            for _ in range(frames):
                decode_tpdo1(frame)
            return (time.perf_counter_ns() - t0) / frames / 1e3

        def canopen_rx() -> float:
            t0 = time.perf_counter_ns()
            for _ in range(frames):
                tp.on_message(tp.cob_id, frame, 0.0)
                (tp.map[0].raw, tp.map[1].raw, tp.map[2].raw)
            return (time.perf_counter_ns() - t0) / frames / 1e3

        runs: dict[str, list[float]] = {k: [] for k in ("tx", "tx_base", "rx", "rx_base")}
        for _ in range(repeats):
            runs["tx"].append(ours_tx())
            runs["tx_base"].append(canopen_tx())
            runs["rx"].append(ours_rx())
            runs["rx_base"].append(canopen_rx())
            while peer.recv(0) is not None:  # what the other end received, dropped
                pass
        # the same bytes both ways
        rp.map[0].raw, rp.map[1].raw = 0x1F, -4242
        same_tx = bytes(rp.data) == encode_rpdo1(0x1F, -4242)
        tp.on_message(tp.cob_id, frame, 0.0)
        same_rx = (tp.map[0].raw, tp.map[1].raw, tp.map[2].raw) == decode_tpdo1(frame)
    finally:
        bus.shutdown()
        peer.shutdown()
    med = {k: statistics.median(v) for k, v in runs.items()}
    return {
        "frames": frames,
        "repeats": repeats,
        "rpdo_us": med["tx"],
        "rpdo_canopen_us": med["tx_base"],
        "tpdo_us": med["rx"],
        "tpdo_canopen_us": med["rx_base"],
        "ratio_rpdo": med["tx_base"] / med["tx"],
        "ratio_tpdo": med["rx_base"] / med["rx"],
        # five drives at 1 kHz: five RPDOs out, five TPDOs in, each tick
        "extra_us_per_tick_5_drives": 5 * (med["tx_base"] - med["tx"] + med["rx_base"] - med["rx"]),
        "same_bytes": same_tx and same_rx,
    }
