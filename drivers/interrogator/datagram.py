"""Tendril's interrogator datagram, version 1 (the vendor's format is not public).

Little-endian, one sample per UDP datagram::

    offset  size  field
    0       4     magic         b"TNDR"
    4       2     version       uint16, 1
    6       2     flags         uint16, 0 (reserved)
    8       8     sequence      uint64, +1 per sample from the sender
    16      8     stamp_ns      int64, sample time in ns (the sender's monotonic clock)
    24      2     count         uint16, number of wavelengths
    26      8·n   wavelengths   float64 each, nm, in the layout's order (station-major,
                                then the temperature reference if configured)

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
]

MAGIC = b"TNDR"
VERSION = 1
HEADER = struct.Struct("<4sHHQqH")
MAX_COUNT = 1024
#: the keys a malformed datagram is counted under
REASONS = ("short", "magic", "version", "count", "size", "nonfinite")


@dataclass(frozen=True)
class Sample:
    sequence: int
    stamp_ns: int
    wavelengths_nm: tuple[float, ...]
    received_ns: int = 0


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
        magic, version, _flags, seq, stamp, count = HEADER.unpack_from(data)
        if magic != MAGIC:
            raise MalformedDatagramError("magic", f"{magic!r} is not {MAGIC!r}")
        if version != VERSION:
            raise MalformedDatagramError(
                "version", f"version {version}, this parser reads {VERSION}"
            )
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


def encode(sequence: int, stamp_ns: int, wavelengths_nm: tuple[float, ...] | list[float]) -> bytes:
    """One version-1 datagram."""
    n = len(wavelengths_nm)
    return HEADER.pack(MAGIC, VERSION, 0, sequence, stamp_ns, n) + struct.pack(
        f"<{n}d", *wavelengths_nm
    )
