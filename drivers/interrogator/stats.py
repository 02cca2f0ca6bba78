"""Sequence accounting of a datagram stream: gaps, duplicates, reordering, malformed."""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field

__all__ = ["SequenceStats"]

_EMPTY = 2**64 - 1  # a slot never written (that sequence number would read as a duplicate)


@dataclass
class SequenceStats:
    """Counts, exact as long as a duplicate or a late datagram arrives within ``window``
    sequence numbers of the newest one.

    * ``received``: datagrams that parsed; ``unique``: distinct sequence numbers among them;
    * ``duplicates``: a sequence number seen before; ``reordered``: arrived after a newer one;
    * ``gap_events``: jumps past the next expected number; ``missing``: numbers between the
      first and the newest never received (late arrivals fill them back in);
    * ``malformed``: per reason (:data:`~drivers.interrogator.datagram.REASONS`).

    The sequence numbers seen are a fixed ring indexed by ``seq % window`` (O(1), allocated
    once). It was an ``OrderedDict`` trimmed to ``window``: its table is rebuilt every few
    ``window`` insertions, a 4 ms stall holding the GIL (at 1 kHz at 65 s, 196 s, 306 s, …),
    which is when the real-time loop's rare late ticks happened.
    """

    window: int = 65536
    received: int = 0
    unique: int = 0
    duplicates: int = 0
    reordered: int = 0
    gap_events: int = 0
    first: int | None = None
    newest: int | None = None
    malformed: dict[str, int] = field(default_factory=dict)
    _seen: array[int] = field(default_factory=lambda: array("Q"), repr=False)

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError("window must be ≥ 1")
        self._seen = array("Q", [_EMPTY]) * self.window  # uint64, as the datagram's field

    def add(self, seq: int) -> bool:
        """Account for one parsed datagram; True when it is new (not a duplicate)."""
        self.received += 1
        slot = seq % self.window
        if self._seen[slot] == seq:
            self.duplicates += 1
            return False
        self._seen[slot] = seq
        self.unique += 1
        if self.newest is None or self.first is None:
            self.first = self.newest = seq
        elif seq > self.newest:
            if seq > self.newest + 1:
                self.gap_events += 1
            self.newest = seq
        else:
            self.reordered += 1
            self.first = min(self.first, seq)
        return True

    def bad(self, reason: str) -> None:
        self.malformed[reason] = self.malformed.get(reason, 0) + 1

    @property
    def missing(self) -> int:
        if self.newest is None or self.first is None:
            return 0
        return self.newest - self.first + 1 - self.unique

    def as_dict(self) -> dict[str, object]:
        return {
            "received": self.received,
            "unique": self.unique,
            "duplicates": self.duplicates,
            "reordered": self.reordered,
            "gap_events": self.gap_events,
            "missing": self.missing,
            "malformed": dict(self.malformed),
            "malformed_total": sum(self.malformed.values()),
        }
