"""The strain source over UDP: a receiver thread, the newest sample for the loop, a bounded
buffer of every sample for recording, and the stream's statistics.

What it trusts (docs/protocols.md "What the receivers trust"):

* only datagrams from the configured sender (:meth:`UdpInterrogator.accept_from`; none set:
  any sender, and the device settings say so) are parsed; the rest are counted (``foreign``);
* the newest sample is chosen through :class:`~drivers.interrogator.stats.NewestGate`: a
  sequence jump (a restart, a stray number) is taken up only after a few consistent samples;
* a sample of peaks (flag PEAKS) has them assigned to gratings by wavelength window
  (:mod:`drivers.interrogator.peaks`: missing, extra and ambiguous peaks counted);
* a wavelength outside ``plausible_nm`` of its grating's λ₀ (0 nm, 1e9 nm, NaN, a wrong
  channel) is held back: the loop gets NaN for that grating and drops its station (the
  shape is interpolated over the others), the sample counted (``implausible``). A sample with
  no station left, or with an implausible temperature reference, is not used at all
  (``unused``): the loop keeps the last good one and goes stale if nothing good follows (an
  interlock); it never computes with a held-back reading. The recording keeps what came.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterable
from dataclasses import replace

from core.params import FBGLayout
from drivers.errors import MalformedDatagramError
from drivers.interrogator.datagram import TendrilParser, WavelengthParser
from drivers.interrogator.peaks import PeakAssigner
from drivers.interrogator.receiver import SampleReceiver

__all__ = ["UdpInterrogator"]


class UdpInterrogator(SampleReceiver):
    """Receives interrogator datagrams on ``(host, port)`` (port 0: any free one, see
    :attr:`address`). The loop calls :meth:`latest` (never blocks); the recorder drains
    :meth:`drain`. A datagram that does not parse is counted under its reason and dropped;
    the thread itself failing is stored and raised by the next :meth:`latest`."""

    def __init__(
        self,
        layout: FBGLayout,
        host: str = "127.0.0.1",
        port: int = 0,
        parser: WavelengthParser | None = None,
        buffer_samples: int = 100_000,
        name: str = "interrogator",
        sources: Iterable[tuple[str, int | None]] | None = None,
        plausible_nm: float = 20.0,
        assigner: PeakAssigner | None = None,
    ) -> None:
        super().__init__(layout, name, buffer_samples, plausible_nm, assigner)
        self.parser = parser or TendrilParser(layout.wavelength_count)
        #: (host, port or None for any port) a datagram may come from; None: any sender
        self.sources: set[tuple[str, int | None]] | None = None if sources is None else set(sources)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self._sock.bind((host, port))
        self._sock.settimeout(0.05)
        self.address: tuple[str, int] = self._sock.getsockname()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{name}-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    data, sender = self._sock.recvfrom(65536)
                except TimeoutError:
                    continue
                except OSError:
                    if self._stop.is_set():
                        return
                    raise
                now = time.monotonic_ns()
                if not self._trusted(sender):
                    with self._data_lock:
                        self.stats.foreign += 1
                    continue
                try:
                    s = self.parser.parse(data)
                except MalformedDatagramError as e:
                    with self._data_lock:
                        self.stats.bad(e.reason)
                    continue
                self._take(replace(s, received_ns=now))
        except BaseException as e:  # stored, raised on the next call: never swallowed
            self._fail(e)

    def accept_from(self, host: str, port: int | None = None) -> None:
        """Datagrams are taken only from ``host`` (and ``port``, if given) from now on (more
        than one sender may be allowed: each call adds one)."""
        with self._data_lock:
            self.sources = (self.sources or set()) | {(host, port)}

    def stop_accepting(self, host: str, port: int | None = None) -> None:
        """Undo one :meth:`accept_from` (a sender that will not come: its start failed)."""
        with self._data_lock:
            if self.sources is not None:
                self.sources = self.sources - {(host, port)}

    def _trusted(self, sender: tuple[str, int]) -> bool:
        src = self.sources
        return src is None or (sender[0], sender[1]) in src or (sender[0], None) in src

    def _shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
