"""Tendril's interrogator datagram, version 1 (the vendor's format is not public).

Little-endian, one sample per UDP datagram::

    offset  size  field
    0       4     magic         b"TNDR"
    4       2     version       uint16, 1
    6       2     flags         uint16: 0, or 1 (PEAKS: the sample carries peaks per channel)
    8       8     sequence      uint64, +1 per sample from the sender
    16      8     stamp_ns      int64, sample time in ns (the sender's monotonic clock)
    24      2     count         uint16, number of wavelengths
    26      8·n   wavelengths   float64 each, nm, in the layout's order (station-major,
                                then the temperature reference if configured)

With flag PEAKS the wavelengths are an interrogator's peaks, as found, and between ``count`` and
them come ``u16 channels`` and ``channels × u16`` peaks per channel (summing to ``count``);
the receiver assigns them to gratings by wavelength window (:mod:`drivers.interrogator.peaks`),
as it does a Hyperion's.

Parsers sit behind :class:`WavelengthParser`, so a vendor's format is one more subclass.
"""

from __future__ import annotations

import math
import struct
from abc import ABC, abstractmethod
from dataclasses import dataclass

from drivers.errors import MalformedDatagramError

__all__ = [
    "HEADER",
    "MAGIC",
    "MAX_COUNT",
    "REASONS",
    "Sample",
    "TendrilParser",
    "WavelengthParser",
    "encode",
    "encode_peaks",
]

MAGIC = b"TNDR"
VERSION = 1
HEADER = struct.Struct("<4sHHQqH")
MAX_COUNT = 1024
FLAG_PEAKS = 1
MAX_CHANNELS = 64
#: the keys a malformed datagram is counted under
REASONS = ("short", "magic", "version", "count", "size", "nonfinite")


@dataclass(frozen=True)
class Sample:
    sequence: int
    stamp_ns: int
    wavelengths_nm: tuple[float, ...]
    received_ns: int = 0
    #: peaks per channel (channel 1 first) when ``wavelengths_nm`` are an interrogator's
    #: peaks, not yet one per grating; empty: one wavelength per grating, in order
    peak_counts: tuple[int, ...] = ()


class WavelengthParser(ABC):
    """Bytes of one datagram → one :class:`Sample`, or :class:`MalformedDatagramError`."""

    @abstractmethod
    def parse(self, data: bytes) -> Sample: ...


class TendrilParser(WavelengthParser):
    """Version 1 of the format above; ``expected_count`` (if given) must match."""

    def __init__(self, expected_count: int | None = None) -> None:
        self.expected_count = expected_count

    def parse(self, data: bytes) -> Sample:
        if len(data) < HEADER.size:
            raise MalformedDatagramError(
                "short", f"{len(data)} bytes, the header alone is {HEADER.size}"
            )
        magic, version, flags, seq, stamp, count = HEADER.unpack_from(data)
        if magic != MAGIC:
            raise MalformedDatagramError("magic", f"{magic!r} is not {MAGIC!r}")
        if version != VERSION:
            raise MalformedDatagramError(
                "version", f"version {version}, this parser reads {VERSION}"
            )
        if flags & FLAG_PEAKS:
            return self._peaks(data, seq, stamp, count)
        if (
            count == 0
            or count > MAX_COUNT
            or (self.expected_count is not None and count != self.expected_count)
        ):
            want = self.expected_count if self.expected_count is not None else f"1…{MAX_COUNT}"
            raise MalformedDatagramError("count", f"{count} wavelengths, expected {want}")
        size = HEADER.size + 8 * count
        if len(data) != size:
            raise MalformedDatagramError(
                "size", f"{len(data)} bytes for {count} wavelengths ({size})"
            )
        values = struct.unpack_from(f"<{count}d", data, HEADER.size)
        if not all(math.isfinite(v) for v in values):
            raise MalformedDatagramError("nonfinite", "a wavelength is NaN or infinite")
        return Sample(seq, stamp, values)

    def _peaks(self, data: bytes, seq: int, stamp: int, count: int) -> Sample:
        at = HEADER.size
        if len(data) < at + 2:
            raise MalformedDatagramError("short", f"{len(data)} bytes, no channel count")
        (channels,) = struct.unpack_from("<H", data, at)
        if not 1 <= channels <= MAX_CHANNELS or count > MAX_COUNT:
            raise MalformedDatagramError(
                "count", f"{channels} channels, {count} peaks (1 … {MAX_CHANNELS}, ≤ {MAX_COUNT})"
            )
        size = at + 2 + 2 * channels + 8 * count
        if len(data) != size:
            raise MalformedDatagramError(
                "size", f"{len(data)} bytes for {count} peaks on {channels} channels ({size})"
            )
        counts = struct.unpack_from(f"<{channels}H", data, at + 2)
        if sum(counts) != count:
            raise MalformedDatagramError(
                "count", f"peak counts {list(counts)} do not sum to {count}"
            )
        values = struct.unpack_from(f"<{count}d", data, at + 2 + 2 * channels)
        if not all(math.isfinite(v) for v in values):
            raise MalformedDatagramError("nonfinite", "a peak is NaN or infinite")
        return Sample(seq, stamp, values, peak_counts=counts)


def encode_peaks(
    sequence: int,
    stamp_ns: int,
    peaks_by_channel: list[list[float]] | tuple[tuple[float, ...], ...],
) -> bytes:
    """One version-1 datagram with flag PEAKS: an interrogator's peaks per channel."""
    counts = [len(p) for p in peaks_by_channel]
    flat = [float(x) for p in peaks_by_channel for x in p]
    return (
        HEADER.pack(MAGIC, VERSION, FLAG_PEAKS, sequence, stamp_ns, len(flat))
        + struct.pack(f"<H{len(counts)}H", len(counts), *counts)
        + struct.pack(f"<{len(flat)}d", *flat)
    )


def encode(sequence: int, stamp_ns: int, wavelengths_nm: tuple[float, ...] | list[float]) -> bytes:
    """One version-1 datagram."""
    n = len(wavelengths_nm)
    return HEADER.pack(MAGIC, VERSION, 0, sequence, stamp_ns, n) + struct.pack(
        f"<{n}d", *wavelengths_nm
    )
