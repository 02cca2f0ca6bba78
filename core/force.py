"""Tip-force estimate from FBG strains that knows the actuation (§VI-D, and beyond the paper).

The paper reads the axial force as E·A·ε₀ at the distal station and notes that the tendons'
tension shows in it too. Here both the axial and the lateral force come from one weighted least
squares per sample, with the actuation taken out (planar: bends about body y, loads in x–z):

* the **tension profile** of every tendon from its motor-side tension (the drives' torque
  feedback) and the testbed's lumped capstan friction (drivers/sim/testbed.py: T₂ = T₁ e^(−µβz)
  at each guide, β the bend over the guide spacing, z the slip direction the motor's travel sets
  by the Dahl law, the routing into the base a wrap of ``entry_wrap_deg``), marched base → tip
  with the curvature the tensions and the last force estimate give (eqs. 26–28 with the local
  tension). Its parameters are the ``sim.*`` calibration: on hardware they stand for the real
  routing as far as that calibration does;
* at each valid station k (arc length s_k, interval i) two equations in the tip force F:

      EI κ_k − Σ_t d_t T_t(s_k)   = [(p_tip − p_k) × F]_y        (bending: the moment left)
      E·A ε₀,k + Σ_t T_t(s_k)     = F · t_k                      (axial: the tendons compress)

  with p_k, t_k from the reconstructed shape, weighted by their variance: the strain noise
  through eq. 37 (white from sample to sample), and the tension feedback's rounding and lag
  (its rate × ``force_tension_lag_s``) through the profile and a model term (all slowly
  varying: a bias, not noise);
* the load's point: the tip, unless a force at another backbone node explains the stations
  clearly better (``LOCATE_CHI2``): stations distal of a load see none of it, so a contact on
  the shaft's side is located between stations and its force estimated there;
* a Kalman filter on F (random walk, ``force_filter_N_per_sqrt_s``) that averages the white
  part, and opens when the innovations say the force moves faster than that (``NIS_JUMP``);
  the covariance it reports adds the bias part back, which no filter averages down. That is
  the estimate the console shows; contact when F is significant along its own direction
  (``Z_CONTACT`` σ) and above ``force_contact_N`` for ``CONTACT_SAMPLES`` samples in a row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.params import Manipulator
from core.so3 import Array, CArray
from core.tendons import TendonModel, dahl_slip, guide_bounds_mm

__all__ = ["ForceEstimate", "TipForceEstimator"]

#: the contact test: the force's magnitude over its σ along its own direction beyond this
#: (3.3σ: 99.95 % of free-space samples stay under it, one-sided), and below Z_RELEASE to clear
Z_CONTACT = 3.3
Z_RELEASE = 1.65
#: samples in a row the test must pass to raise (or fail to clear) the contact alarm
CONTACT_SAMPLES = 3
#: the filter opens (its covariance widened, the gain near 1 for one sample) after this many
#: samples in a row with a normalised innovation beyond NIS_JUMP (χ², 2 dof, 99.7 %): a force
#: stepping or ramping faster than the random walk, which would otherwise lag by 0.2 s
NIS_JUMP = 11.6
JUMP_SAMPLES = 2
#: how much better (in χ²) a load on the shaft's side must fit than one at the tip to be taken
LOCATE_CHI2 = 16.0
#: while the tip does not explain the strains, the whole shaft is searched every this many
#: samples (the point found is kept in between: a contact moves little in 0.1 s)
LOCATE_EVERY = 10


@dataclass(frozen=True)
class ForceEstimate:
    """One sample's estimate (base frame x–z; N)."""

    force_N: Array  # (3,) filtered, base frame (y = 0)
    covariance_N2: Array  # (3, 3) of ``force_N``
    raw_force_N: Array  # (3,) this sample's least squares alone
    axial_N: float  # compressive force along the tip's tangent, −F·t (pushing on the tip: > 0)
    axial_sigma_N: float
    lateral_N: float  # F · n, n the tip's in-plane normal (t turned by +90° toward +x)
    lateral_sigma_N: float
    #: the paper's E·A·ε₀ at the distal station, uncorrected (N, tension positive)
    paper_axial_N: float
    #: the tendons' compression at the distal station that the axial estimate takes out, N
    tendon_compression_N: float
    in_contact: bool
    #: the force's magnitude over its σ along its own direction (its significance)
    z_score: float
    chi2_per_dof: float  # misfit of the sample's equations at the chosen point
    #: arc length of the load's point: the tip, or a point on the shaft's side that fits better
    load_s_mm: float

    @property
    def magnitude_N(self) -> float:
        return float(math.hypot(self.force_N[0], self.force_N[2]))


@dataclass(frozen=True, slots=True)
class _Nodes:
    """The reconstructed backbone's nodes as plain floats (x, z; mm), for the per-sample path."""

    X: list[float]
    Z: list[float]

    def at(self, where: tuple[int, int, float]) -> tuple[float, float]:
        """The point between two nodes (:meth:`TipForceEstimator._at`'s (below, above, w))."""
        a, b, w = where
        X, Z = self.X, self.Z
        return X[a] + w * (X[b] - X[a]), Z[a] + w * (Z[b] - Z[a])


class TipForceEstimator:
    """Per-sample tip force for one manipulator; keeps the friction state and the filter."""

    def __init__(self, manip: Manipulator, rate_hz: float | None = None) -> None:
        tm = TendonModel(manip)
        if np.any(np.abs(tm.arm[:, 0]) > 1e-12):
            raise ValueError("the tip-force estimate needs a planar testbed (tendons bending x–z)")
        sim, sens = manip.sim, manip.sensing
        self.mu = sim.friction_coefficient
        self.wrap_rad = math.radians(sim.entry_wrap_deg)
        # the capstan law's largest factor: over the entry wrap and the whole bend range of
        # every segment. The march takes the curvature from the tensions it marches, which for
        # a slackening tendon (z < 0) under a large tension feeds back on itself without this
        # bound (exp overflowed: the loop's tick failed, a drive set beyond the FBG's bend)
        total_rad = self.wrap_rad + len(manip.segments) * math.radians(manip.control.max_bend_deg)
        self._g_max = math.exp(self.mu * total_rad)
        self._mub_max = self.mu * total_rad
        self.reversal_mm = sim.friction_reversal_mm
        self.p = tm.arm.shape[0]
        self.arm = tm.arm[:, 1].tolist()
        ends = manip.segment_ends_mm
        tendon_end = [ends[k] for k in tm.seg_of_tendon]
        self.bounds = guide_bounds_mm(manip)
        self.h = np.diff(self.bounds).tolist()
        mids = 0.5 * (self.bounds[1:] + self.bounds[:-1])
        seg_of_int = np.minimum(np.searchsorted(np.array(ends), mids), len(ends) - 1)
        self.EI = np.array(manip.segment_bending_stiffness_Nmm2())[seg_of_int].tolist()
        self.mid_mm = mids
        self.active = [
            [t for t in range(self.p) if tendon_end[t] >= self.bounds[i + 1] - 1e-9]
            for i in range(len(self.h))
        ]
        self.guide = [
            [tendon_end[t] > self.bounds[i + 1] + 1e-9 for t in range(self.p)]
            for i in range(len(self.h))
        ]
        self.stations_mm = np.asarray(manip.fbg.stations_mm, dtype=float)
        self.station_interval = np.minimum(
            np.searchsorted(self.bounds, self.stations_mm, side="right") - 1, len(self.h) - 1
        ).tolist()
        self.EI_station = [self.EI[i] for i in self.station_interval]
        self._station_intervals = set(self.station_interval)
        self._intervals = [
            (
                self.h[i],
                self.EI[i],
                [(t, self.arm[t]) for t in self.active[i]],
                [t for t in self.active[i] if self.guide[i][t]],
            )
            for i in range(len(self.h))
        ]
        self.EA_N = manip.backbone_axial_stiffness_N
        # the station fit's covariance of (κ_x, κ_y, ε₀) for the strain noise the force assumes
        from core.fbg.stations import StationFit

        cov = StationFit(manip.fbg).covariance * (sens.force_noise_ue / manip.fbg.noise_ue) ** 2
        self.sigma_kappa = math.sqrt(cov[1, 1])  # 1/mm
        self.sigma_eps0 = math.sqrt(cov[2, 2]) * 1e-6
        self.sigma_T = sens.force_tension_sigma_N
        self.sigma_model_Nmm = sens.force_model_sigma_Nmm
        self.sigma_model_N = sens.force_model_sigma_N
        self.q2 = sens.force_filter_N_per_sqrt_s**2
        self.contact_N = sens.force_contact_N
        self.dt = 1.0 / (rate_hz or manip.control.rate_hz)
        self.L = manip.length_mm
        self._axial_zero = sens.force_axial_zero_N
        self.lag_s = sens.force_tension_lag_s
        self.reset()

    def reset(self) -> None:
        """Forget the filter and the friction state (pretensioned: every tendon pulled in)."""
        self.z = [1.0] * self.p
        self.u_last: list[float] | None = None
        self.F = np.zeros(2)
        self._P = (1.0, 0.0, 1.0)  # N² (11, 12, 22): know nothing at first
        self._Rb = (0.0, 0.0, 0.0)  # the bias part of the last sample's covariance
        self._load_s = self.L
        self._search_in = 0  # samples until the next search along the shaft
        self._T_hist: list[list[float]] = []  # the last motor tensions (their rate)
        self._grid_key: tuple[int, float, float] | None = None
        S = self.stations_mm.size
        self._last_ct = [0.0] * S  # each station's tendon compression in the last sample
        # … when the FBG references were last set (a tare; sensing.force_axial_zero_N)
        zero = list(self._axial_zero)
        self._ct_tare = zero if len(zero) == S else [0.0] * S
        self._contact = False
        self._flips = 0
        self._jumps = 0

    def rehome(self) -> None:
        """The motors' positions were zeroed (homing) without the shafts moving: the next
        sample's positions are a new reference, not travel (the slip state is kept)."""
        self.u_last = None

    def tare(self) -> tuple[float, ...]:
        """The FBG references were just reset (ε₀ := 0 now): the tendons' compression of the
        last sample is the axial zero from now on (its stations' compression is added back).
        Returns it, per station (N): ``sensing.force_axial_zero_N``, to store with the tare."""
        self._ct_tare = list(self._last_ct)
        # kept for :meth:`reset` too (a reset after the devices were opened anew lost it, and
        # the estimate read the tendons' whole compression, 1.9–6.5 N, as a tip force)
        self._axial_zero = tuple(self._ct_tare)
        return tuple(self._ct_tare)

    def _friction_state(self, pull_in_mm: Array) -> None:
        """The slip direction per tendon from the motors' travel, by the testbed's Dahl law."""
        u = [float(x) for x in pull_in_mm]
        if self.u_last is not None:
            du = [a - b for a, b in zip(u, self.u_last, strict=True)]
            self.z = dahl_slip(np.array(self.z), np.array(du), self.reversal_mm).tolist()
        self.u_last = u

    def _profile(
        self, T_motor: Array, ext_Nmm: list[float]
    ) -> tuple[list[float], list[list[float]]]:
        """The profile factor g (T = g T_motor, the tension ∂T/∂T_motor) of every tendon through
        each station's interval, marched base → tip with the curvature of the tensions and
        ``ext_Nmm``; and the motor tensions (≥ 0)."""
        mu, z = self.mu, self.z
        Tm = [max(float(x), 0.0) for x in T_motor]
        g = [math.exp(-mu * self.wrap_rad * z[t]) for t in range(self.p)]
        at_station: dict[int, list[float]] = {}
        for i, (h, EI, arms, guides) in enumerate(self._intervals):
            if i in self._station_intervals:
                at_station[i] = g.copy()
            m = ext_Nmm[i]
            for t, a in arms:
                m += a * Tm[t] * g[t]
            mub = min(mu * abs(m / EI) * h, self._mub_max)
            for t in guides:
                g[t] = min(g[t] * math.exp(-mub * z[t]), self._g_max)
        return Tm, [at_station[i] for i in self.station_interval]

    def _at(self, s: Array, q: float) -> tuple[int, int, float]:
        """Where ``q`` lies on the node grid ``s``: (node below, node above, weight above)."""
        j = min(max(int(np.searchsorted(s, q)), 1), s.size - 1)
        w = (q - float(s[j - 1])) / float(s[j] - s[j - 1])
        return j - 1, j, min(max(w, 0.0), 1.0)

    def _grid(self, s: Array) -> None:
        """The stations' and the intervals' places on the reconstruction's grid (cached)."""
        key = (s.size, float(s[0]), float(s[-1]))
        if key == self._grid_key:
            return
        self._grid_key = key
        self._st_at = [self._at(s, q) for q in self.stations_mm.tolist()]
        self._st_tan = [
            min(max(int(np.searchsorted(s, q)), 1), s.size - 1) for q in self.stations_mm
        ]
        self._mid_at = [self._at(s, q) for q in self.mid_mm.tolist()]

    def update(
        self,
        kappa_y_per_mm: Array,
        axial_ue: Array,
        valid: Array,
        nodes_xz: CArray,
        s_nodes_mm: Array,
        tension_motor_N: Array,
        pull_in_mm: Array,
    ) -> ForceEstimate:
        """One sample: station κ_y (S,) and ε₀ (S,) from eq. 37, which stations are valid, the
        reconstructed backbone (x + i z nodes at ``s_nodes_mm``, base frame), the drives'
        motor-side tensions and pull-ins. Plain floats on the per-sample path (≈ 0.1 ms).

        In steps: the tendons' slip (:meth:`_friction_state`); the last estimate's moment
        along the shaft (:meth:`_load_moments`); each tendon's tension profile through the
        guides (:meth:`_profile`) and the tension feedback's lag (:meth:`_lag_variance`); what
        the load leaves at each valid station (:meth:`_station_rows`); the least-squares force
        at the tip or at the located side contact (:meth:`_fit_load`); the Kalman filter
        (:meth:`_filter`); the debounced contact alarm (:meth:`_contact_alarm`)."""
        self._friction_state(pull_in_mm)
        nodes = np.asarray(nodes_xz, dtype=complex)
        s = np.asarray(s_nodes_mm, dtype=float)
        self._grid(s)
        bb = _Nodes(nodes.real.tolist(), nodes.imag.tolist())
        Tm, g_st = self._profile(tension_motor_N, self._load_moments(bb, s))
        v_lag = self._lag_variance(Tm)
        st, paper, compression_distal = self._station_rows(
            bb,
            Tm,
            g_st,
            v_lag,
            np.asarray(valid, dtype=bool).tolist(),
            np.asarray(kappa_y_per_mm, dtype=float).tolist(),
            np.asarray(axial_ue, dtype=float).tolist(),
        )
        # predict (random walk), then update with this sample's least squares
        q = self.q2 * self.dt
        p11, p12, p22 = self._P[0] + q, self._P[1], self._P[2] + q
        raw = (math.nan, math.nan)
        chi2 = math.nan
        if len(st) >= 2:
            fit = self._fit_load(nodes, s, bb, st)
            raw, chi2 = fit[0], fit[4]
            self._Rb = fit[2]
            p11, p12, p22 = self._filter(raw, fit[1], (p11, p12, p22))
        self._P = (p11, p12, p22)
        fx, fz = float(self.F[0]), float(self.F[1])
        rb = self._Rb
        c11, c12, c22 = p11 + rb[0], p12 + rb[1], p22 + rb[2]
        mag = math.hypot(fx, fz)
        # significance along the force's own direction (a vector test would let a tiny but
        # sharply known lateral part carry a noisy axial one over the floor)
        if mag > 0.0:
            ux, uz = fx / mag, fz / mag
            z_dir = mag / math.sqrt(ux * ux * c11 + 2 * ux * uz * c12 + uz * uz * c22)
        else:
            z_dir = 0.0
        self._contact_alarm(mag, z_dir)
        # the tip's frame: tangent from the last step, normal toward +x
        X, Z = bb.X, bb.Z
        ttx, ttz = X[-1] - X[-2], Z[-1] - Z[-2]
        nt = math.hypot(ttx, ttz)
        ttx, ttz = ttx / nt, ttz / nt
        nnx, nnz = ttz, -ttx
        cov3 = np.zeros((3, 3))
        cov3[0, 0], cov3[0, 2], cov3[2, 0], cov3[2, 2] = c11, c12, c12, c22
        va = ttx * ttx * c11 + 2 * ttx * ttz * c12 + ttz * ttz * c22
        vl = nnx * nnx * c11 + 2 * nnx * nnz * c12 + nnz * nnz * c22
        return ForceEstimate(
            np.array([fx, 0.0, fz]),
            cov3,
            np.array([raw[0], 0.0, raw[1]]),
            -(fx * ttx + fz * ttz),
            math.sqrt(va),
            fx * nnx + fz * nnz,
            math.sqrt(vl),
            paper,
            compression_distal,
            self._contact,
            z_dir,
            chi2,
            self._load_s,
        )

    def _load_moments(self, bb: _Nodes, s: Array) -> list[float]:
        """The last estimate's moment about y at each guide interval's middle (planar:
        M = Δz F_x − Δx F_z, from the load's point; none beyond it), N·mm: the load's part in
        the curvature the tension profile is marched with."""
        load_s = min(self._load_s, float(s[-1]))
        lx, lz = bb.at(self._at(s, load_s))
        fx, fz = float(self.F[0]), float(self.F[1])
        ext = []
        for q, at in zip(self.mid_mm.tolist(), self._mid_at, strict=True):
            if q < load_s:
                px, pz = bb.at(at)
                ext.append((lz - pz) * fx - (lx - px) * fz)
            else:
                ext.append(0.0)
        return ext

    def _lag_variance(self, Tm: list[float]) -> list[float]:
        """Each tension's variance from the feedback's lag behind the strains (a drive's torque
        comes with the next SYNC's answer): its rate over the last samples × the lag, squared
        (N²)."""
        hist = self._T_hist
        hist.append(Tm)
        if len(hist) > 4:
            del hist[0]
        span = (len(hist) - 1) * self.dt
        rate = [(hist[-1][t] - hist[0][t]) / span if span > 0 else 0.0 for t in range(self.p)]
        return [(r * self.lag_s) ** 2 for r in rate]

    def _station_rows(
        self,
        bb: _Nodes,
        Tm: list[float],
        g_st: list[list[float]],
        v_lag: list[float],
        ok: list[bool],
        kap: list[float],
        eps: list[float],
    ) -> tuple[list[tuple[float, ...]], float, float]:
        """Per valid station, what the load leaves there and how well it is known: (s, x, z,
        tangent x, z, the moment EI κ_y − Σ a T (N·mm), the axial force EA ε₀ + Σ T − the
        tare's (N), their white and bias variances). Also the distal station's uncorrected
        axial force (the paper's EA ε₀) and its tendons' compression, N."""
        X, Z = bb.X, bb.Z
        st: list[tuple[float, ...]] = []
        compression_distal = paper = math.nan
        sT2 = self.sigma_T**2
        for k, sk in enumerate(self.stations_mm.tolist()):
            if not ok[k]:
                continue
            act = self.active[self.station_interval[k]]
            gk = g_st[k]
            j = self._st_tan[k]
            tx, tz = X[j] - X[j - 1], Z[j] - Z[j - 1]
            nt = math.hypot(tx, tz)
            xk, zk = bb.at(self._st_at[k])
            EI = self.EI_station[k]
            N_meas = self.EA_N * eps[k] * 1e-6
            c_t = m_t = v_t = v_m = 0.0
            for t in act:
                T = Tm[t] * gk[t]
                c_t += T
                m_t += self.arm[t] * T
                g2 = gk[t] * gk[t] * (sT2 + v_lag[t])
                v_t += g2
                v_m += self.arm[t] ** 2 * g2
            st.append(
                (
                    sk,
                    xk,
                    zk,
                    tx / nt,
                    tz / nt,
                    EI * kap[k] - m_t,  # the moment the load leaves at the station
                    N_meas + c_t - self._ct_tare[k],  # the axial force it leaves
                    (EI * self.sigma_kappa) ** 2,
                    (self.EA_N * self.sigma_eps0) ** 2,
                    v_m + self.sigma_model_Nmm**2,
                    v_t + self.sigma_model_N**2,
                )
            )
            self._last_ct[k] = c_t
            compression_distal, paper = c_t - self._ct_tare[k], N_meas
        return st, paper, compression_distal

    def _fit_load(
        self, nodes: CArray, s: Array, bb: _Nodes, st: list[tuple[float, ...]]
    ) -> tuple[Any, ...]:
        """This sample's least-squares force (:meth:`_fit_at`): at the tip when the tip
        explains the stations; else at the point :meth:`_locate` finds along the shaft (every
        ``LOCATE_EVERY`` samples), and between searches at the last point found while it still
        fits clearly better."""
        X, Z = bb.X, bb.Z
        fit = self._fit_at(st, X[-1], Z[-1], self.L)
        if fit[3] <= LOCATE_CHI2:
            self._load_s = self.L  # the tip explains it: no search
        elif self._search_in <= 0:
            fit = self._locate(nodes, s, st, fit)
            self._search_in = LOCATE_EVERY
        else:
            self._search_in -= 1
            if self._load_s < self.L:
                j = int(np.clip(np.searchsorted(s, self._load_s), 0, s.size - 1))
                side = self._fit_at(st, X[j], Z[j], float(s[j]))
                if fit[3] - side[3] > LOCATE_CHI2:
                    fit = side
                else:
                    self._load_s = self.L
        return fit

    def _filter(
        self,
        raw: tuple[float, float],
        Rw: tuple[float, float, float],
        P: tuple[float, float, float],
    ) -> tuple[float, float, float]:
        """The Kalman update of the force (``self.F``) with this sample's least squares
        ``raw`` (white covariance ``Rw``) from the predicted covariance ``P`` (11, 12, 22):
        K = P (P + R)⁻¹; F += K (raw − F); P = (I − K) P. A force that changes faster than the
        random walk allows (a contact's onset): innovations beyond ``NIS_JUMP`` for
        ``JUMP_SAMPLES`` samples in a row open the filter. Returns the new P."""
        p11, p12, p22 = P
        fx, fz = float(self.F[0]), float(self.F[1])
        e1, e2 = raw[0] - fx, raw[1] - fz
        a11, a12, a22 = p11 + Rw[0], p12 + Rw[1], p22 + Rw[2]
        det = a11 * a22 - a12 * a12
        i11, i12, i22 = a22 / det, -a12 / det, a11 / det
        nis = i11 * e1 * e1 + 2 * i12 * e1 * e2 + i22 * e2 * e2
        self._jumps = self._jumps + 1 if nis > NIS_JUMP else 0
        if self._jumps >= JUMP_SAMPLES:
            p11, p12, p22 = p11 + 9 * Rw[0], p12 + 9 * Rw[1], p22 + 9 * Rw[2]
            a11, a12, a22 = p11 + Rw[0], p12 + Rw[1], p22 + Rw[2]
            det = a11 * a22 - a12 * a12
            i11, i12, i22 = a22 / det, -a12 / det, a11 / det
        k11 = p11 * i11 + p12 * i12
        k12 = p11 * i12 + p12 * i22
        k21 = p12 * i11 + p22 * i12
        k22 = p12 * i12 + p22 * i22
        fx += k11 * e1 + k12 * e2
        fz += k21 * e1 + k22 * e2
        self.F = np.array([fx, fz])
        n11 = (1 - k11) * p11 - k12 * p12
        n12 = (1 - k11) * p12 - k12 * p22
        n22 = -k21 * p12 + (1 - k22) * p22
        return n11, n12, n22

    def _contact_alarm(self, mag: float, z_dir: float) -> None:
        """The contact alarm, debounced: ``CONTACT_SAMPLES`` samples in a row over the
        threshold (``Z_CONTACT`` σ and ``force_contact_N``) to raise it, under the release
        threshold (``Z_RELEASE`` σ, half the force) to clear it."""
        if self._contact:
            flip = not (z_dir > Z_RELEASE and mag > 0.5 * self.contact_N)
        else:
            flip = z_dir > Z_CONTACT and mag > self.contact_N
        self._flips = self._flips + 1 if flip else 0
        if self._flips >= CONTACT_SAMPLES:
            self._contact, self._flips = not self._contact, 0

    @staticmethod
    def _fit_at(
        st: list[tuple[float, ...]], px: float, pz: float, s_load: float
    ) -> tuple[
        tuple[float, float],
        tuple[float, float, float],
        tuple[float, float, float],
        float,
        float,
    ]:
        """The weighted least squares for a force at (px, pz), arc length ``s_load``: the
        stations proximal of it see it. Returns F, its white and bias covariances (11, 12,
        22), χ² and χ²/dof."""
        n11 = n12 = n22 = b1 = b2 = yy = 0.0
        w11 = w12 = w22 = q11 = q12 = q22 = 0.0
        rows = 0
        for sk, xk, zk, tx, tz, yb, ya, vwb, vwa, vbb, vba in st:
            for a1, a2, y, vw, vb in (
                ((pz - zk), -(px - xk), yb, vwb, vbb),
                (tx, tz, ya, vwa, vba),
            ):
                if sk >= s_load - 1e-9:
                    a1 = a2 = 0.0
                w = 1.0 / (vw + vb)
                n11 += w * a1 * a1
                n12 += w * a1 * a2
                n22 += w * a2 * a2
                b1 += w * a1 * y
                b2 += w * a2 * y
                yy += w * y * y
                ww = w * w
                w11 += ww * vw * a1 * a1
                w12 += ww * vw * a1 * a2
                w22 += ww * vw * a2 * a2
                q11 += ww * vb * a1 * a1
                q12 += ww * vb * a1 * a2
                q22 += ww * vb * a2 * a2
                rows += 1
        n11 += 1e-12
        n22 += 1e-12
        det = n11 * n22 - n12 * n12
        i11, i12, i22 = n22 / det, -n12 / det, n11 / det
        f1, f2 = i11 * b1 + i12 * b2, i12 * b1 + i22 * b2

        def sandwich(m11: float, m12: float, m22: float) -> tuple[float, float, float]:
            # N⁻¹ M N⁻¹ for symmetric 2 × 2
            a11, a12 = i11 * m11 + i12 * m12, i11 * m12 + i12 * m22
            a21, a22 = i12 * m11 + i22 * m12, i12 * m12 + i22 * m22
            return a11 * i11 + a12 * i12, a11 * i12 + a12 * i22, a21 * i12 + a22 * i22

        chi2 = max(0.0, yy - (b1 * f1 + b2 * f2))
        return (
            (f1, f2),
            sandwich(w11, w12, w22),
            sandwich(q11, q12, q22),
            chi2,
            chi2 / max(1, rows - 2),
        )

    def _locate(
        self,
        nodes: CArray,
        s: Array,
        st: list[tuple[float, ...]],
        tip_fit: tuple[Any, ...],
    ) -> tuple[Any, ...]:
        """The load's point: the fit of a force at every backbone node beyond the first valid
        station (stations distal of it see none of it), the tip kept unless another point fits
        better by ``LOCATE_CHI2`` (a load on the shaft's side). Taken only when the tip's fit
        is that poor, or the load was elsewhere the sample before."""
        sk = np.array([r[0] for r in st])
        xk = np.array([r[1] + 1j * r[2] for r in st])
        tk = np.array([r[3] + 1j * r[4] for r in st])
        yv = np.array([r[5] for r in st] + [r[6] for r in st])
        vw = np.array([r[7] for r in st] + [r[8] for r in st])
        vb = np.array([r[9] for r in st] + [r[10] for r in st])
        w = 1.0 / (vw + vb)
        K = sk.size
        cand = np.flatnonzero(s > sk[0] + 1e-9)[:-1]  # the tip is ``tip_fit``
        if cand.size == 0:
            self._load_s = self.L
            return tip_fit
        near = s[cand][:, None] > sk[None, :] + 1e-9  # (C, K): station k sees the load
        d = nodes[cand][:, None] - xk[None, :]  # (C, K) arm from each station to the load
        A = np.zeros((cand.size, 2 * K, 2))
        A[:, :K, 0] = np.where(near, d.imag, 0.0)
        A[:, :K, 1] = np.where(near, -d.real, 0.0)
        A[:, K:, 0] = np.where(near, tk.real[None, :], 0.0)
        A[:, K:, 1] = np.where(near, tk.imag[None, :], 0.0)
        Aw = A * w[None, :, None]
        N = np.einsum("cki,ckj->cij", Aw, A) + np.eye(2) * 1e-12
        b = np.einsum("cki,k->ci", Aw, yv)
        Fc = np.linalg.solve(N, b[..., None])[..., 0]
        chi2 = float(yv @ (w * yv)) - np.einsum("ci,ci->c", b, Fc)
        best = int(np.argmin(chi2))
        if tip_fit[3] - chi2[best] <= LOCATE_CHI2:
            self._load_s = self.L
            return tip_fit
        c = int(cand[best])
        self._load_s = float(s[c])
        return self._fit_at(st, float(nodes[c].real), float(nodes[c].imag), float(s[c]))
