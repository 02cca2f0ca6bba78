"""What every network interrogator receiver does with a parsed sample, whatever its wire
(Tendril's UDP datagram, a Hyperion's TCP peak stream): peaks assigned to gratings by
wavelength window (:mod:`drivers.interrogator.peaks`), implausible gratings held back, the
newest sample chosen by sequence (:class:`~drivers.interrogator.stats.NewestGate`), every
sample kept for recording, all of it counted (docs/protocols.md "What the receivers trust").
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import replace
from typing import Any

from core.params import FBGLayout
from drivers.interrogator.datagram import Sample
from drivers.interrogator.peaks import PeakAssigner
from drivers.interrogator.stats import NewestGate, SequenceStats
from drivers.roles import StrainSource

__all__ = ["SampleReceiver"]


class SampleReceiver(StrainSource):
    """The loop's side (:meth:`latest`, never blocks), the recorder's (:meth:`drain`) and the
    counters (:meth:`statistics`); a subclass's receiving thread calls :meth:`_take` with each
    parsed sample (its wavelengths in the layout's order, or peaks per channel with
    ``peak_counts``)."""

    def __init__(
        self,
        layout: FBGLayout,
        name: str,
        buffer_samples: int = 100_000,
        plausible_nm: float = 20.0,
        assigner: PeakAssigner | None = None,
    ) -> None:
        super().__init__(name)
        self.stats = SequenceStats()
        self.gate = NewestGate()
        self.plausible_nm = float(plausible_nm)
        self.assigner = assigner
        self._newest: Sample | None = None
        self._buffer: deque[Sample] = deque(maxlen=buffer_samples)
        #: samples pushed out of the full buffer before a drain took them (never silent)
        self.buffer_overflows = 0
        self._data_lock = threading.Lock()
        self.layout = layout

    @property
    def layout(self) -> FBGLayout:
        return self._layout

    @layout.setter
    def layout(self, value: FBGLayout) -> None:
        """A new layout (a tare's λ₀): the plausibility and peak windows follow it."""
        self._layout = value
        self._lambda0 = tuple(value.reference_wavelengths_nm)
        self._fibres = len(value.fibres)
        self._stations = len(value.stations_mm)
        if getattr(self, "assigner", None) is not None:
            assert self.assigner is not None
            self.assigner.layout = value

    def _take(self, sample: Sample) -> None:
        """One parsed sample (called by the receiving thread)."""
        if sample.peak_counts:
            sample = self._assigned(sample)
        screened, held = self._screen(sample.wavelengths_nm)
        with self._data_lock:
            if held:
                self.stats.implausible += 1
            if screened is None:
                self.stats.unused += 1
            else:
                # the gate first: a restarted stream reuses numbers the statistics
                # have seen (they would read as duplicates until the ring wrapped)
                take, resync = self.gate.offer(sample.sequence)
                if resync:
                    self.stats.rebase()
                    self.stats.resyncs += 1
                self.stats.add(sample.sequence)
                if take:
                    self._newest = replace(sample, wavelengths_nm=screened) if held else sample
            if len(self._buffer) == self._buffer.maxlen:
                self.buffer_overflows += 1
            self._buffer.append(sample)

    def _assigned(self, sample: Sample) -> Sample:
        """Peaks per channel → one wavelength per grating (NaN: missing or ambiguous)."""
        if self.assigner is None:
            self.assigner = PeakAssigner(self._layout, plausible_nm=self.plausible_nm)
        flat, out, i = sample.wavelengths_nm, [], 0
        for c in sample.peak_counts:
            out.append(flat[i : i + c])
            i += c
        with self._data_lock:
            lam = self.assigner.assign(out)
        return replace(sample, wavelengths_nm=lam, peak_counts=())

    def _screen(self, lam: tuple[float, ...]) -> tuple[tuple[float, ...] | None, int]:
        """The wavelengths with every grating outside ``plausible_nm`` of its λ₀ (or not
        finite) replaced by NaN, and how many; None for the wavelengths when no station is
        left or the temperature reference (past the gratings; finite and > 0 only) is bad."""
        w, ref = self.plausible_nm, self._lambda0
        n = len(ref)
        held = [k for k, x in enumerate(lam[:n]) if not abs(x - ref[k]) <= w]  # NaN: held
        bad_ref = any(not (math.isfinite(x) and x > 0.0) for x in lam[n:])
        if not held and not bad_ref:
            return lam, 0
        stations = {k // self._fibres for k in held}
        if bad_ref or len(stations) == self._stations:
            return None, len(held)
        out = list(lam)
        for k in held:
            out[k] = math.nan
        return tuple(out), len(held)

    # -- the loop's side -----------------------------------------------------------------------

    def latest(self) -> Sample | None:
        """The newest sample (by sequence number), or None before the first."""
        self.check()
        with self._data_lock:
            return self._newest

    def drain(self) -> list[Sample]:
        """Every sample received since the last drain (oldest first), for recording."""
        self.check()
        with self._data_lock:
            out = list(self._buffer)
            self._buffer.clear()
        return out

    def statistics(self) -> dict[str, Any]:
        with self._data_lock:
            out = self.stats.as_dict()
            if self.assigner is not None:
                out.update(self.assigner.counts.as_dict())
            out["buffer_overflows"] = self.buffer_overflows
        return out
