"""The strain source over UDP: a receiver thread, the newest sample for the loop, a bounded
buffer of every sample for recording, and the stream's statistics."""

from __future__ import annotations

import socket
import threading
import time
from collections import deque

from core.params import FBGLayout
from drivers.errors import MalformedDatagramError
from drivers.interrogator.datagram import Sample, TendrilParser, WavelengthParser
from drivers.interrogator.stats import SequenceStats
from drivers.roles import StrainSource

__all__ = ["UdpInterrogator"]


class UdpInterrogator(StrainSource):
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
    ) -> None:
        super().__init__(name)
        self.layout = layout
        self.parser = parser or TendrilParser(layout.wavelength_count)
        self.stats = SequenceStats()
        self._newest: Sample | None = None
        self._buffer: deque[Sample] = deque(maxlen=buffer_samples)
        self._data_lock = threading.Lock()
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
                    data = self._sock.recv(65536)
                except TimeoutError:
                    continue
                except OSError:
                    if self._stop.is_set():
                        return
                    raise
                now = time.monotonic_ns()
                try:
                    s = self.parser.parse(data)
                except MalformedDatagramError as e:
                    with self._data_lock:
                        self.stats.bad(e.reason)
                    continue
                sample = Sample(s.sequence, s.stamp_ns, s.wavelengths_nm, now)
                with self._data_lock:
                    if self.stats.add(sample.sequence) and (
                        self._newest is None or sample.sequence > self._newest.sequence
                    ):
                        self._newest = sample
                    self._buffer.append(sample)
        except BaseException as e:  # stored, raised on the next call: never swallowed
            self._fail(e)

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

    def statistics(self) -> dict[str, object]:
        with self._data_lock:
            return self.stats.as_dict()

    def _shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
