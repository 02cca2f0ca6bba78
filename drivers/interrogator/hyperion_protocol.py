"""The Luna (formerly Micron Optics) Hyperion protocol's bytes, as Luna's public Python API
(``hyperion.py`` 2.0, MIT) reads and writes them; shared by the driver
(:mod:`drivers.interrogator.hyperion`) and the simulated instrument
(:mod:`drivers.interrogator.sim_hyperion`). Native byte order of the instrument: little-endian.

Commands (TCP, port 51971 by default), one request, one response::

    request   u8 options, u8 0, u16 len(command), u32 len(argument), command, argument (ASCII)
    response  u8 status (0: success), u8 type, u16 len(message), u32 len(content),
              message (ASCII, human readable), content (binary: ``I`` u32, ``B`` u8, text …)

The peak stream (TCP, port 51972): the instrument sends, per scan, a response header as above
(status 0, no message) and as content::

    u16 length      24 + 2 · channels (this header and the peak counts)
    u16 version
    u32 reserved
    u64 serial      the instrument's serial number
    u32 seconds     timestamp, integral part (instrument's UTC clock)
    u32 nanoseconds timestamp, fractional part in ns
    i16 × channels  peaks found on each channel
    f64 × peaks     the peaks, nm, channel 1's first

``#GetPeaks`` on the command port answers with the same content.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.errors import MalformedDatagramError

__all__ = [
    "COMMAND_PORT",
    "REQUEST",
    "RESPONSE",
    "STREAM_PEAKS_PORT",
    "PeaksFrame",
    "encode_peaks",
    "encode_request",
    "encode_response",
    "parse_peaks",
]

COMMAND_PORT = 51971
STREAM_PEAKS_PORT = 51972
REQUEST = struct.Struct("<BBHI")
RESPONSE = struct.Struct("<BBHI")
PEAKS_HEADER = struct.Struct("<HHIQII")
#: at most this many channels and peaks per frame are taken (an si255 has 16 channels with
#: hundreds of peaks each; beyond this a frame is refused as malformed)
MAX_CHANNELS = 64
MAX_PEAKS = 8192


@dataclass(frozen=True)
class PeaksFrame:
    """One scan: the instrument's serial number, its timestamp (ns since the epoch of its
    clock) and the peaks per channel (nm; ``peaks[0]`` is channel 1)."""

    serial: int
    stamp_ns: int
    peaks: tuple[tuple[float, ...], ...]
    version: int = 0


def encode_request(command: str, argument: str = "", options: int = 0) -> bytes:
    c, a = command.encode("ascii"), argument.encode("ascii")
    return REQUEST.pack(options, 0, len(c), len(a)) + c + a


def encode_response(content: bytes = b"", message: str = "", status: int = 0) -> bytes:
    m = message.encode("ascii", "replace")
    return RESPONSE.pack(status, 0, len(m), len(content)) + m + content


def encode_peaks(
    serial: int, stamp_ns: int, peaks: Sequence[Sequence[float]], version: int = 1
) -> bytes:
    counts = [len(p) for p in peaks]
    flat = [float(x) for p in peaks for x in p]
    sec, frac = divmod(int(stamp_ns), 1_000_000_000)
    head = PEAKS_HEADER.pack(
        PEAKS_HEADER.size + 2 * len(counts), version, 0, serial, sec & 0xFFFF_FFFF, frac
    )
    return head + struct.pack(f"<{len(counts)}h", *counts) + struct.pack(f"<{len(flat)}d", *flat)


def parse_peaks(content: bytes | bytearray | memoryview) -> PeaksFrame:
    """One peak frame's content, checked: its lengths agree, its counts are ≥ 0, its peaks are
    finite; else :class:`MalformedDatagramError` under a reason of
    :data:`~drivers.interrogator.datagram.REASONS`."""
    n = len(content)
    if n < PEAKS_HEADER.size:
        raise MalformedDatagramError(
            "short", f"{n} bytes, the peaks header alone is {PEAKS_HEADER.size}"
        )
    length, version, _res, serial, sec, frac = PEAKS_HEADER.unpack_from(content)
    channels, rem = divmod(length - PEAKS_HEADER.size, 2)
    if length < PEAKS_HEADER.size or rem or channels > MAX_CHANNELS or length > n:
        raise MalformedDatagramError(
            "count", f"header length {length} does not give 1 … {MAX_CHANNELS} channels"
        )
    counts = struct.unpack_from(f"<{channels}h", content, PEAKS_HEADER.size)
    total = sum(counts)
    if any(c < 0 for c in counts) or total > MAX_PEAKS:
        raise MalformedDatagramError("count", f"peak counts {list(counts)}")
    if n != length + 8 * total:
        raise MalformedDatagramError(
            "size", f"{n} bytes for {total} peaks on {channels} channels ({length + 8 * total})"
        )
    flat = struct.unpack_from(f"<{total}d", content, length)
    if not all(math.isfinite(v) for v in flat):
        raise MalformedDatagramError("nonfinite", "a peak is NaN or infinite")
    out, i = [], 0
    for c in counts:
        out.append(flat[i : i + c])
        i += c
    if frac >= 1_000_000_000:
        raise MalformedDatagramError("size", f"timestamp fraction {frac} ns is ≥ 1 s")
    return PeaksFrame(serial, sec * 1_000_000_000 + frac, tuple(out), version)
