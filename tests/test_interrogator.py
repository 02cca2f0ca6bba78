"""The interrogator role: datagram bytes, malformed input, sequence accounting over real UDP
on 127.0.0.1, the simulated sender, and failure surfacing."""

from __future__ import annotations

import math
import socket
import struct
import time
from typing import Any

import numpy as np
import pytest

from core.fbg import strain_to_wavelengths_nm
from core.params import Manipulator
from drivers.errors import DeviceFaultError, MalformedDatagramError
from drivers.interrogator import (
    SequenceStats,
    SimInterrogator,
    TendrilParser,
    UdpInterrogator,
    WavelengthParser,
    encode,
)
from drivers.interrogator.datagram import REASONS, Sample
from drivers.sim import SimTestbed


def newest(rx: UdpInterrogator) -> Sample:
    """The receiver's newest sample (there is one)."""
    s = rx.latest()
    assert s is not None
    return s


def strain_of(rx: UdpInterrogator) -> tuple[Sample, Any]:
    """The newest sample and its strains (there is one)."""
    got = rx.latest_strain_ue()
    assert got is not None
    return got


def wait_for(cond: Any, timeout: Any = 3.0) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.005)
    return False


def handled(rx: Any) -> Any:
    st = rx.statistics()
    return st["received"] + st["malformed_total"]


def test_datagram_bytes_are_as_documented() -> None:
    data = encode(7, 123456789, [1550.125, 1530.5])
    assert data.hex() == (
        "544e4452"  # b"TNDR"
        "0100"  # version 1
        "0000"  # flags
        "0700000000000000"  # sequence 7
        "15cd5b0700000000"  # stamp 123456789 ns
        "0200"  # two wavelengths
        + struct.pack("<d", 1550.125).hex()
        + struct.pack("<d", 1530.5).hex()
    )
    s = TendrilParser().parse(data)
    assert (s.sequence, s.stamp_ns, s.wavelengths_nm) == (7, 123456789, (1550.125, 1530.5))


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"TNDR\x01", "short"),
        (b"XXXX" + encode(1, 2, [1550.0])[4:], "magic"),
        (encode(1, 2, [1550.0])[:4] + b"\x02\x00" + encode(1, 2, [1550.0])[6:], "version"),
        (encode(1, 2, [1550.0] * 11), "count"),
        (encode(1, 2, [1550.0] * 12)[:-3], "size"),
        (encode(1, 2, [1550.0] * 12) + b"\x00", "size"),
        (encode(1, 2, [1550.0] * 11 + [float("nan")]), "nonfinite"),
    ],
)
def test_malformed_datagrams_name_their_reason(data: Any, reason: Any) -> None:
    with pytest.raises(MalformedDatagramError) as e:
        TendrilParser(expected_count=12).parse(data)
    assert e.value.reason == reason


def test_ten_thousand_random_and_malformed_datagrams_are_counted_not_fatal(
    manip: Manipulator,
) -> None:
    rng = np.random.default_rng(0)
    good = encode(0, 0, [1550.0] * 12)
    kinds = []
    with UdpInterrogator(manip.fbg) as rx:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        expected = dict.fromkeys(REASONS, 0)
        for i in range(10_000):
            k = int(rng.integers(0, 6))
            if k == 0:
                d = rng.bytes(int(rng.integers(0, 26)))
                expected["short"] += 1
            elif k == 1:
                d = rng.bytes(4) + good[4:]
                d = d if d[:4] != b"TNDR" else b"XXXX" + good[4:]
                expected["magic"] += 1
            elif k == 2:
                d = encode(i, 0, [1550.0] * int(rng.integers(1, 12)))
                expected["count"] += 1
            elif k == 3:
                d = good + rng.bytes(int(rng.integers(1, 2000)))
                expected["size"] += 1
            elif k == 4:
                vals = [1550.0] * 12
                vals[int(rng.integers(0, 12))] = float(rng.choice([np.nan, np.inf, -np.inf]))
                d = encode(i, 0, vals)
                expected["nonfinite"] += 1
            else:
                d = encode(i, 0, [1550.0] * 12)
            kinds.append(k)
            tx.sendto(d, rx.address)
            if i % 100 == 99:  # let the receiver catch up: no loss to a small socket buffer
                assert wait_for(lambda n=i + 1: handled(rx) >= n)
        tx.close()
        n_good = kinds.count(5)
        assert wait_for(lambda: handled(rx) >= 10_000)
        st = rx.statistics()
        assert st["received"] == n_good
        assert {k: v for k, v in st["malformed"].items() if v} == {
            k: v for k, v in expected.items() if v
        }
        assert rx.latest() is not None  # still running, still serving the loop


def test_gaps_duplicates_and_reordering_are_counted_exactly(manip: Manipulator) -> None:
    lam = strain_to_wavelengths_nm(np.zeros(12), manip.fbg)[0].tolist()
    seqs = list(range(200))
    for lost in (17, 18, 19, 90, 150):  # 3 gap events: 17–19, 90, 150
        seqs.remove(lost)
    seqs += [40, 41, 120]  # duplicates
    seqs[100], seqs[101] = seqs[101], seqs[100]  # one reordered pair
    with UdpInterrogator(manip.fbg) as rx:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for n, s in enumerate(seqs, start=1):
            tx.sendto(encode(s, s * 1000, lam), rx.address)
            if n % 50 == 0:  # let the receiver catch up: no loss to a small socket buffer
                assert wait_for(lambda n=n: handled(rx) >= n)
        tx.close()
        assert wait_for(lambda: rx.statistics()["received"] == len(seqs))
        st = rx.statistics()
        assert st["duplicates"] == 3
        assert st["reordered"] == 1
        assert st["gap_events"] == 4  # 17–19, 90, 150, and the swapped pair's jump
        assert st["missing"] == 5
        assert newest(rx).sequence == 199
        assert len(rx.drain()) == len(seqs) and rx.drain() == []


def test_sequence_stats_fill_gaps_with_late_arrivals() -> None:
    st = SequenceStats()
    for s in (0, 1, 4, 2, 3, 3):
        st.add(s)
    assert (st.missing, st.reordered, st.duplicates, st.gap_events) == (0, 2, 1, 1)


def test_sequence_stats_stay_exact_over_many_windows_in_fixed_memory() -> None:
    """The seen-set is a ring of ``window`` slots: after 5 windows of samples it is the same
    size, duplicates within the window are still caught and older ones age out."""
    st = SequenceStats(window=1000)
    for seq in range(5000):
        assert st.add(seq)
    assert len(st._seen) == 1000 and st.unique == 5000 and st.missing == 0
    assert not st.add(4500) and st.duplicates == 1  # within the window
    assert st.add(3000)  # older than the window: no longer known, counted as late
    assert st.reordered == 1
    assert st.add(2**64 - 2) and st.gap_events == 1  # the datagram's uint64 range
    with pytest.raises(ValueError, match="window"):
        SequenceStats(window=0)


def test_simulated_interrogator_streams_the_testbeds_strains(manip: Manipulator) -> None:
    sim = SimTestbed(manip, seed=1)
    with (
        UdpInterrogator(manip.fbg) as rx,
        SimInterrogator(manip.fbg, sim.strains_ue, rx.address[1], rate_hz=1000.0) as tx,
    ):
        assert wait_for(lambda: rx.statistics()["received"] >= 500)
        tx.close()
        time.sleep(0.05)
        st = rx.statistics()
        assert st["missing"] == 0 and st["duplicates"] == 0 and st["malformed_total"] == 0
        sample, strain = strain_of(rx)
        # straight at rest: the bending part is the calibrated noise (2.6 µε rms); each
        # station's mean is the shaft's axial strain, the pretension's compression: the
        # testbed's own, exactly (the noise averaged over three fibres)
        per_station = strain.reshape(4, 3)
        eps0 = per_station.mean(axis=1)
        assert np.abs(per_station - eps0[:, None]).max() < 6 * manip.sim.fbg_noise_ue
        assert np.abs(eps0 - sim.shape.station_axial_ue).max() < 6 * manip.sim.fbg_noise_ue
        assert sample.received_ns >= sample.stamp_ns


def test_a_failing_receiver_thread_is_raised_on_the_next_call(manip: Manipulator) -> None:
    class Broken(WavelengthParser):
        def parse(self, data: Any) -> Sample:
            raise RuntimeError("parser bug")

    rx = UdpInterrogator(manip.fbg, parser=Broken())
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.sendto(b"anything", rx.address)
    tx.close()
    assert wait_for(lambda: rx._failure is not None)
    with pytest.raises(DeviceFaultError, match="interrogator: background thread failed"):
        rx.latest()
    rx.close()
    rx.close()  # safe twice
    with pytest.raises(DeviceFaultError, match=r"closed|background"):
        rx.latest()


def test_rate_is_validated(manip: Manipulator) -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        SimInterrogator(manip.fbg, lambda: np.zeros(12), 9, rate_hz=50.0)


def test_cli_sim_interrogator_sends_to_a_receiver(manip: Manipulator) -> None:
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    with UdpInterrogator(manip.fbg) as rx:
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "cli",
                "sim",
                "interrogator",
                "--rate",
                "500",
                "--port",
                str(rx.address[1]),
                "--duration",
                "1.0",
            ],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 0, p.stderr
        assert wait_for(lambda: rx.statistics()["received"] >= 300)
        assert rx.statistics()["missing"] == 0
    bad = subprocess.run(
        [sys.executable, "-m", "cli", "sim", "interrogator", "--rate", "50", "--port", "9"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--rate: must be within 100" in bad.stderr


def test_closed_loop_over_real_udp_at_100_hz(manip: Manipulator) -> None:
    """The loop's sense path over the wire: the simulated testbed streams at 1 kHz over UDP,
    the loop takes the newest sample each 10 ms tick, steers, and moves the testbed."""
    from core.controller import Controller
    from core.fbg import LoopSensor
    from core.trajectory import timed_path

    sim = SimTestbed(manip, seed=4)
    ctl = Controller(manip, "cl", gain_per_s=30.0)  # the shipped scenarios' gain
    sensor = LoopSensor(manip, planar=True)
    path = timed_path("polyline", np.array([[0, 0, 160.0], [-8, 0, 163.0]]), 5.0, (0.3, 0.8))
    errors = []
    with (
        UdpInterrogator(manip.fbg) as rx,
        SimInterrogator(manip.fbg, sim.strains_ue, rx.address[1], rate_hz=1000.0),
    ):
        assert wait_for(lambda: rx.latest() is not None)
        t0 = time.monotonic()
        tick = 0
        while tick * ctl.dt_s < path.duration_s:
            t = tick * ctl.dt_s
            _, strain = strain_of(rx)
            meas = sensor.points_xz(strain, float(ctl.q[0]))
            x, v = path.at(t)
            step = ctl.step_xz(t, x, v, meas, sensor.s_nodes_mm)
            sim.apply(step.tendons.pull_in_mm, float(step.q[0]))
            errors.append(float(np.linalg.norm(step.error_mm)))
            tick += 1
            delay = t0 + tick * ctl.dt_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        st = rx.statistics()
    assert st["missing"] == 0 and st["malformed_total"] == 0 and st["received"] > 1000
    true_tip = sim.shape.p_tip_mm
    assert np.linalg.norm((true_tip - path.at(path.duration_s)[0])[[0, 2]]) < 0.5
    assert np.mean(errors[-20:]) < 0.3


# --- what the receiver trusts (a spoofed sensor must not move the robot) -----------------------
def _seen(rx: Any) -> Any:
    st = rx.statistics()
    return st["received"] + st["malformed_total"] + st["foreign"] + st["unused"]


def test_datagrams_from_anyone_but_the_configured_sender_are_dropped(manip: Manipulator) -> None:
    lam = strain_to_wavelengths_nm(np.zeros(12), manip.fbg)[0].tolist()
    good = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good.bind(("127.0.0.1", 0))
    evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with UdpInterrogator(manip.fbg, sources=[("127.0.0.1", good.getsockname()[1])]) as rx:
        good.sendto(encode(1, 0, lam), rx.address)
        assert wait_for(lambda: _seen(rx) >= 1)
        bent = [x + 3.0 for x in lam]  # a "bent" shape from a stranger on the same machine
        for seq in range(2, 50):
            evil.sendto(encode(seq, 0, bent), rx.address)
        assert wait_for(lambda: rx.statistics()["foreign"] == 48)
        assert newest(rx).sequence == 1 and newest(rx).wavelengths_nm == tuple(lam)
        assert rx.statistics()["received"] == 1
    good.close()
    evil.close()


def test_a_sequence_jump_cannot_pin_the_stream_and_a_restart_is_taken_up(
    manip: Manipulator,
) -> None:
    lam = strain_to_wavelengths_nm(np.zeros(12), manip.fbg)[0].tolist()
    with UdpInterrogator(manip.fbg) as rx:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def send(seqs: Any, n_before: Any) -> Any:
            for s in seqs:
                tx.sendto(encode(s, 0, lam), rx.address)
            assert wait_for(lambda: _seen(rx) >= n_before + len(seqs))
            return n_before + len(seqs)

        n = send(range(1, 11), 0)
        n = send([10**9], n)  # one stray datagram far ahead
        assert newest(rx).sequence == 10
        n = send(range(11, 21), n)  # the real stream goes on, and is used
        assert newest(rx).sequence == 20
        n = send([2**64 - 2, 2**64 - 1], n)  # the u64 range's end: no overflow anywhere
        assert newest(rx).sequence == 20
        n = send(range(0, 4), n)  # the interrogator restarted: not yet confirmed
        assert newest(rx).sequence == 20
        n = send([4], n)  # the fifth consistent sample: taken up
        assert newest(rx).sequence == 4 and rx.statistics()["resyncs"] == 1
        tx.close()
        rx.check()  # the receiver thread is alive


def test_an_implausible_grating_drops_its_station_never_the_loop(manip: Manipulator) -> None:
    """0 nm or 1e9 nm on one grating: the loop gets NaN there (that station dropped, the
    strains of the others exact); a bad grating at every station: the sample is not used."""
    lam = strain_to_wavelengths_nm(np.zeros(12), manip.fbg)[0].tolist()
    with UdpInterrogator(manip.fbg, plausible_nm=20.0) as rx:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(encode(1, 0, lam), rx.address)
        assert wait_for(lambda: rx.latest() is not None and newest(rx).sequence == 1)
        zero = [0.0, *lam[1:]]  # grating 0: station 1
        tx.sendto(encode(2, 0, zero), rx.address)
        assert wait_for(lambda: newest(rx).sequence == 2)
        sample, strain = strain_of(rx)
        assert math.isnan(sample.wavelengths_nm[0]) and math.isnan(strain[0])
        assert np.allclose(strain[1:], 0.0, atol=1e-9)
        huge = list(lam)
        huge[5] = 1e9  # station 2
        tx.sendto(encode(3, 0, huge), rx.address)
        assert wait_for(lambda: newest(rx).sequence == 3)
        assert np.isnan(strain_of(rx)[1]).tolist() == [k == 5 for k in range(12)]
        every = list(lam)
        for k in (0, 4, 8, 11):  # one per station: nothing left
            every[k] = 1400.0
        tx.sendto(encode(4, 0, every), rx.address)
        assert wait_for(lambda: _seen(rx) >= 4)
        st = rx.statistics()
        assert st["implausible"] == 3 and st["unused"] == 1
        assert newest(rx).sequence == 3  # the loop keeps the last usable sample (then stale)
        tx.sendto(encode(5, 0, lam), rx.address)
        assert wait_for(lambda: newest(rx).sequence == 5)
        assert not np.isnan(strain_of(rx)[1]).any()
        # the recording keeps what came
        raw = [s.wavelengths_nm for s in rx.drain()]
        assert raw[1][0] == 0.0 and raw[2][5] == 1e9
        tx.close()
