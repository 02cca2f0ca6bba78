"""Peaks → gratings: an interrogator reports the peaks it found on each channel, not one
wavelength per grating; a grating that drops out or a spurious peak would shift every later
one if they were taken in order. Each configured grating takes the one peak within its window
around its λ₀ on its fibre's channel instead:

* exactly one peak in the window: the grating's wavelength;
* none: the grating is missing (NaN: its station is dropped, as for an implausible reading);
* two or more: ambiguous (NaN, counted apart);
* a peak in no grating's window: extra (counted, otherwise ignored).

Each window is centred on the grating's last assigned peak (it follows the grating as the shaft
bends), λ₀ at first and again after a tare. ``window_nm`` 0 picks 0.45 × the smallest spacing
of two λ₀ on one channel, at most the receiver's plausibility bound; a peak inside two windows
is neither grating's.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from core.errors import ParameterError
from core.params import FBGLayout

__all__ = ["PeakAssigner", "PeakCounts", "default_channels"]


def default_channels(layout: FBGLayout) -> tuple[int, ...]:
    """Fibre k on channel k + 1 (the instruments number channels from 1)."""
    return tuple(range(1, len(layout.fibres) + 1))


@dataclass
class PeakCounts:
    """Per grating-sample counts since the receiver opened."""

    #: gratings with no peak in their window (a dropout)
    missing: int = 0
    #: peaks within no grating's window (spurious, or a grating not configured)
    extra: int = 0
    #: gratings with two or more peaks in their window (both dropped)
    ambiguous: int = 0
    #: samples whose channel count is fewer than the gratings need
    short: int = 0
    per_grating_missing: list[int] = field(default_factory=list)

    def as_dict(self) -> dict[str, int]:
        return {
            "peaks_missing": self.missing,
            "peaks_extra": self.extra,
            "peaks_ambiguous": self.ambiguous,
            "peaks_short": self.short,
        }


class PeakAssigner:
    """Assigns one sample's peaks (per channel, nm) to the layout's gratings (station-major,
    then the temperature reference if configured): :meth:`assign`."""

    def __init__(
        self,
        layout: FBGLayout,
        channels: Sequence[int] = (),
        reference_channel: int = 0,
        window_nm: float = 0.0,
        plausible_nm: float = 20.0,
    ) -> None:
        self.channels = tuple(channels) or default_channels(layout)
        if len(self.channels) != len(layout.fibres):
            raise ParameterError(
                "channels",
                f"need one channel per fibre ({len(layout.fibres)}), got {len(self.channels)}",
            )
        for i, c in enumerate(self.channels):
            if not isinstance(c, int) or not 1 <= c <= 64:
                raise ParameterError(f"channels[{i}]", f"must be a channel 1 … 64, got {c!r}")
        self.reference_channel = int(reference_channel) or self.channels[0]
        self.requested_window_nm = float(window_nm)
        self.plausible_nm = float(plausible_nm)
        self.counts = PeakCounts()
        self.layout = layout

    @property
    def layout(self) -> FBGLayout:
        return self._layout

    @layout.setter
    def layout(self, value: FBGLayout) -> None:
        """A new λ₀ (a tare): the windows follow it."""
        self._layout = value
        lam0 = list(value.reference_wavelengths_nm)
        nf = len(value.fibres)
        chan = [self.channels[k % nf] for k in range(len(lam0))]
        if value.temperature_reference_nm is not None:
            lam0.append(float(value.temperature_reference_nm))
            chan.append(self.reference_channel)
        self._lam0 = np.array(lam0, dtype=float)
        self._chan = np.array(chan, dtype=int)
        self.max_channel = int(self._chan.max()) if len(chan) else 0
        spacing = math.inf
        for c in set(chan):
            w = np.sort(self._lam0[self._chan == c])
            if len(w) > 1:
                spacing = min(spacing, float(np.diff(w).min()))
        auto = 0.45 * spacing if math.isfinite(spacing) else self.plausible_nm
        win = self.requested_window_nm or min(auto, self.plausible_nm)
        if self.requested_window_nm and self.requested_window_nm > 0.5 * spacing:
            raise ParameterError(
                "peak_window_nm",
                f"{self.requested_window_nm:g} nm makes two gratings' windows overlap "
                f"(their λ₀ are {spacing:g} nm apart on one channel): at most {0.5 * spacing:g}",
            )
        self.window_nm = float(win)
        self._lo = self._lam0 - self.window_nm
        self._hi = self._lam0 + self.window_nm
        self._n = len(lam0)
        #: channel → its gratings, in wavelength order
        by: dict[int, list[int]] = {}
        for k in np.argsort(self._lam0, kind="stable"):
            by.setdefault(int(self._chan[k]), []).append(int(k))
        self._by_channel = by
        #: each grating's window centre: its last assigned peak (tracking), λ₀ at first
        self._centre = [float(x) for x in self._lam0]
        self._lam0_list = [float(x) for x in self._lam0]
        if len(self.counts.per_grating_missing) != len(lam0):
            self.counts.per_grating_missing = [0] * len(lam0)

    def window_of(self, k: int) -> tuple[int, float, float]:
        """Grating ``k``'s channel and window now (nm): around its last assigned peak."""
        c, w = self._centre[k], self.window_nm
        return int(self._chan[k]), c - w, c + w

    def assign(self, peaks_by_channel: Sequence[Sequence[float]]) -> tuple[float, ...]:
        """The gratings' wavelengths (NaN: missing or ambiguous) from the peaks of channels
        1, 2, … (``peaks_by_channel[0]`` is channel 1).

        Each window is centred on the grating's last assigned peak (it tracks the grating as
        the shaft bends: on Case I a grating moved 5 nm from its λ₀, out of a window fixed
        there, and its station was dropped 3 617 times in a served run), but never farther
        than ``plausible_nm`` from λ₀. A peak that falls in two gratings' windows (two tracked
        gratings close together) is neither's: both are ambiguous. A grating missing or
        ambiguous keeps its centre. Plain Python over the few gratings of a channel: 10 µs a
        sample for 12 gratings (numpy's per-call overhead made it 155 µs)."""
        out = [math.nan] * self._n
        c = self.counts
        nch = len(peaks_by_channel)
        if nch < self.max_channel:
            c.short += 1
        w, centre, lam0, bound = self.window_nm, self._centre, self._lam0_list, self.plausible_nm
        for ch in range(1, nch + 1):
            raw = peaks_by_channel[ch - 1]
            pk = sorted(x for x in raw if math.isfinite(x))
            found: dict[int, tuple[int, int]] = {}
            owners: dict[int, int] = {}
            for k in self._by_channel.get(ch, ()):
                i = bisect_left(pk, centre[k] - w)
                j = bisect_right(pk, centre[k] + w, i)
                found[k] = (i, j)
                for m in range(i, j):
                    owners[m] = owners.get(m, 0) + 1
            for k, (i, j) in found.items():
                if j - i == 1 and owners[i] == 1:
                    x = pk[i]
                    out[k] = x
                    if abs(x - lam0[k]) <= bound:
                        centre[k] = x
                elif j == i:
                    c.missing += 1
                    c.per_grating_missing[k] += 1
                else:
                    c.ambiguous += 1
            c.extra += len(pk) - len(owners)
        for ch, ks in self._by_channel.items():
            if ch > nch:
                for k in ks:
                    c.missing += 1
                    c.per_grating_missing[k] += 1
        return tuple(out)
