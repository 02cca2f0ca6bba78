"""The CAN bus's budget: how many bits a second the configured axes need at the loop's rate,
against the bus's bit rate.

Per tick (docs/protocols.md "Bus budget"): one RPDO1 (6 data bytes) to each drive, one SYNC (no
data), one TPDO1 (8 data bytes) from each drive; besides, each drive's heartbeat (1 byte)
every ``heartbeat_ms``. A classic CAN data frame with an 11-bit identifier and ``n`` data
bytes takes at most ``8n + 47 + ⌊(34 + 8n − 1)/4⌋`` bit times: 47 bits of frame (start,
identifier, control, CRC, ACK, end of frame, the 3-bit interframe space) and the worst case
of bit stuffing over the 34 + 8n bits that are stuffed (Davis, Burns, Bril & Lukkien, "CAN
schedulability analysis: refuted, revisited and revised", Real-Time Systems 2007, eq. 1).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BusLoad", "bus_load", "frame_bits", "tick_bits"]

RPDO_BYTES = 6  # controlword u16 + target position i32
TPDO_BYTES = 8  # statusword u16 + position i32 + torque i16
HEARTBEAT_BYTES = 1


def frame_bits(data_bytes: int) -> int:
    """Worst-case bit times of one classic CAN data frame (11-bit identifier), stuffing and
    interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0 … 8 data bytes, not {data_bytes}")
    n = 8 * data_bytes
    return n + 47 + (34 + n - 1) // 4


def tick_bits(axes: int) -> int:
    """The bits one tick puts on the bus: each drive's RPDO1 and TPDO1, one SYNC."""
    return axes * (frame_bits(RPDO_BYTES) + frame_bits(TPDO_BYTES)) + frame_bits(0)


@dataclass(frozen=True)
class BusLoad:
    axes: int
    rate_hz: float
    bitrate: int
    bits_per_s: float

    @property
    def fraction(self) -> float:
        return self.bits_per_s / self.bitrate

    def describe(self) -> str:
        """``5 axes at 1000 Hz need 1.31 Mbit/s, 131 % of 1 Mbit/s``"""
        return (
            f"{self.axes} axes at {self.rate_hz:g} Hz need {self.bits_per_s / 1e6:.2f} Mbit/s, "
            f"{100 * self.fraction:.0f} % of {self.bitrate / 1e6:g} Mbit/s"
        )

    def max_rate_hz(self, limit: float, heartbeat_ms: int) -> float:
        """The highest loop rate these axes fit within ``limit`` of the bus at."""
        hb = self.axes * frame_bits(HEARTBEAT_BYTES) * 1000.0 / heartbeat_ms
        return max(0.0, (limit * self.bitrate - hb) / tick_bits(self.axes))


def bus_load(axes: int, rate_hz: float, bitrate: int, heartbeat_ms: int) -> BusLoad:
    """The bits a second ``axes`` drives need at ``rate_hz`` (cyclic PDOs, SYNC, heartbeats)."""
    hb = axes * frame_bits(HEARTBEAT_BYTES) * 1000.0 / heartbeat_ms
    return BusLoad(axes, rate_hz, bitrate, tick_bits(axes) * rate_hz + hb)
