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
  through eq. 37 (white from sample to sample), and the tension feedback's rounding through the
  profile and a model term (both slowly varying: a bias, not noise);
* the load's point: the tip, unless a force at another backbone node explains the stations
  clearly better (``LOCATE_CHI2``): stations distal of a load see none of it, so a contact on
  the shaft's side is located between stations and its force estimated there;
* a Kalman filter on F (random walk, ``force_filter_N_per_sqrt_s``) that averages the white
  part; the covariance it reports adds the bias part back, which no filter averages down. That
  is the estimate the console shows; contact when F is significant (its Mahalanobis norm beyond
  the χ² bound) and above ``force_contact_N`` for ``CONTACT_SAMPLES`` samples in a row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.params import Manipulator
from core.so3 import Array, CArray
from core.tendons import TendonModel

__all__ = ["ForceEstimate", "TipForceEstimator", "guide_bounds_mm"]

#: χ² (2 dof) bound of the contact test: 99.9 % of free-space samples stay under it
CHI2_CONTACT = 13.8
#: samples in a row the test must pass to raise (or fail to clear) the contact alarm
CONTACT_SAMPLES = 3
#: how much better (in χ²) a load on the shaft's side must fit than one at the tip to be taken
LOCATE_CHI2 = 16.0


def guide_bounds_mm(manip: Manipulator) -> Array:
    """Arc lengths of the base, every tendon guide and every segment end (sorted, unique)."""
    bounds = {0.0}
    start = 0.0
    for seg, end in zip(manip.segments, manip.segment_ends_mm, strict=True):
        n = max(1, round((end - start) / seg.guide_spacing_mm))
        bounds.update(np.linspace(start, end, n + 1).tolist())
        start = end
    return np.array(sorted(bounds))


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
    chi2_per_dof: float  # misfit of the sample's equations at the chosen point
    #: arc length of the load's point: the tip, or a point on the shaft's side that fits better
    load_s_mm: float

    @property
    def magnitude_N(self) -> float:
        return float(math.hypot(self.force_N[0], self.force_N[2]))


class TipForceEstimator:
    """Per-sample tip force for one manipulator; keeps the friction state and the filter."""

    def __init__(self, manip: Manipulator, rate_hz: float | None = None) -> None:
        tm = TendonModel(manip)
        if np.any(np.abs(tm.arm[:, 0]) > 1e-12):
            raise ValueError("the tip-force estimate needs a planar testbed (tendons bending x–z)")
        sim, sens = manip.sim, manip.sensing
        self.mu = sim.friction_coefficient
        self.wrap_rad = math.radians(sim.entry_wrap_deg)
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
        self.reset()

    def reset(self) -> None:
        """Forget the filter and the friction state (pretensioned: every tendon pulled in)."""
        self.z = [1.0] * self.p
        self.u_last: list[float] | None = None
        self.F = np.zeros(2)
        self.P = np.eye(2) * 1.0  # N²: know nothing at first
        self._R_bias = np.zeros((2, 2))
        self._load_s = self.L
        self._contact = False
        self._flips = 0

    def _friction_state(self, pull_in_mm: Array) -> None:
        """The Dahl slip direction per tendon from the motor travel (as the testbed's)."""
        u = [float(x) for x in pull_in_mm]
        if self.u_last is not None:
            for t in range(self.p):
                du = u[t] - self.u_last[t]
                if du != 0.0:
                    sg = 1.0 if du > 0 else -1.0
                    self.z[t] = sg - (sg - self.z[t]) * math.exp(-abs(du) / self.reversal_mm)
        self.u_last = u

    def _profile(
        self, T_motor: Array, ext_Nmm: list[float]
    ) -> tuple[list[list[float]], list[list[float]]]:
        """Tension of every tendon through every interval, and ∂T/∂T_motor (the profile's
        factor), marched base → tip with the curvature of the tensions and ``ext_Nmm``."""
        mu, z = self.mu, self.z
        Tm = [max(float(x), 0.0) for x in T_motor]
        g = [math.exp(-mu * self.wrap_rad * z[t]) for t in range(self.p)]
        T_int, g_int = [], []
        for i, h in enumerate(self.h):
            T = [Tm[t] * g[t] for t in range(self.p)]
            T_int.append(T)
            g_int.append(g.copy())
            m = ext_Nmm[i]
            for t in self.active[i]:
                m += self.arm[t] * T[t]
            beta = abs(m / self.EI[i]) * h
            for t in self.active[i]:
                if self.guide[i][t]:
                    g[t] *= math.exp(-mu * beta * z[t])
        return T_int, g_int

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
        motor-side tensions and pull-ins."""
        self._friction_state(pull_in_mm)
        nodes = np.asarray(nodes_xz, dtype=complex)
        s = np.asarray(s_nodes_mm, dtype=float)
        # the last estimate's moment about y at each interval's middle (planar: M = Δz Fx − Δx
        # Fz, from the load's point; none beyond it)
        pm = np.interp(self.mid_mm, s, nodes.real) + 1j * np.interp(self.mid_mm, s, nodes.imag)
        load_s = min(self._load_s, float(s[-1]))
        d = complex(np.interp(load_s, s, nodes.real), np.interp(load_s, s, nodes.imag)) - pm
        ext = np.where(self.mid_mm < load_s, d.imag * self.F[0] - d.real * self.F[1], 0.0)
        T_int, g_int = self._profile(tension_motor_N, ext.tolist())
        ok = np.asarray(valid, dtype=bool)
        kap = np.asarray(kappa_y_per_mm, dtype=float)
        eps = np.asarray(axial_ue, dtype=float)
        sk_list, xk, tk, y_b, y_a, vw_b, vw_a, vb_b, vb_a = ([] for _ in range(9))
        compression_distal = paper = math.nan
        for k, sk in enumerate(self.stations_mm.tolist()):
            if not ok[k]:
                continue
            i = self.station_interval[k]
            act = self.active[i]
            T, gk = T_int[i], g_int[i]
            j = min(max(int(np.searchsorted(s, sk)), 1), s.size - 1)
            tang = nodes[j] - nodes[j - 1]
            EI = self.EI_station[k]
            N_meas = self.EA_N * float(eps[k]) * 1e-6
            c_t = sum(T[t] for t in act)
            sk_list.append(sk)
            xk.append(complex(np.interp(sk, s, nodes.real), np.interp(sk, s, nodes.imag)))
            tk.append(tang / abs(tang))
            y_b.append(EI * float(kap[k]) - sum(self.arm[t] * T[t] for t in act))
            y_a.append(N_meas + c_t)
            vw_b.append((EI * self.sigma_kappa) ** 2)
            vw_a.append((self.EA_N * self.sigma_eps0) ** 2)
            vb_b.append(sum((self.arm[t] * gk[t] * self.sigma_T) ** 2 for t in act))
            vb_b[-1] += self.sigma_model_Nmm**2
            vb_a.append(sum((gk[t] * self.sigma_T) ** 2 for t in act) + self.sigma_model_N**2)
            compression_distal, paper = c_t, N_meas
        # the tip's frame: tangent from the last step, normal toward +x
        t_tip = nodes[-1] - nodes[-2]
        t_tip /= abs(t_tip)
        n_tip = complex(t_tip.imag, -t_tip.real)
        # predict (random walk), then update with this sample's least squares
        P = self.P + np.eye(2) * (self.q2 * self.dt)
        raw = np.full(2, math.nan)
        chi2 = math.nan
        if len(sk_list) >= 2:
            G, raw, chi2, v_white, v_bias = self._locate(
                nodes,
                s,
                np.array(sk_list),
                np.array(xk),
                np.array(tk),
                y_b + y_a,
                vw_b + vw_a,
                vb_b + vb_a,
            )
            R = (G * v_white) @ G.T  # what the filter averages down
            self._R_bias = (G * v_bias) @ G.T  # what it cannot: added to what it reports
            K = P @ np.linalg.inv(P + R)
            self.F = self.F + K @ (raw - self.F)
            P = (np.eye(2) - K) @ P
        self.P = 0.5 * (P + P.T)
        F, P = self.F, self.P + self._R_bias
        ta = np.array([t_tip.real, t_tip.imag])
        na = np.array([n_tip.real, n_tip.imag])
        m2 = float(F @ np.linalg.solve(P, F))
        mag = float(np.hypot(*F))
        # debounced: CONTACT_SAMPLES samples in a row to raise the alarm, or to clear it
        if self._contact:
            flip = not (m2 > 0.25 * CHI2_CONTACT and mag > 0.5 * self.contact_N)
        else:
            flip = m2 > CHI2_CONTACT and mag > self.contact_N
        self._flips = self._flips + 1 if flip else 0
        if self._flips >= CONTACT_SAMPLES:
            self._contact, self._flips = not self._contact, 0
        cov3 = np.zeros((3, 3))
        cov3[np.ix_([0, 2], [0, 2])] = P
        return ForceEstimate(
            np.array([F[0], 0.0, F[1]]),
            cov3,
            np.array([raw[0], 0.0, raw[1]]),
            float(-F @ ta),
            float(math.sqrt(ta @ P @ ta)),
            float(F @ na),
            float(math.sqrt(na @ P @ na)),
            paper,
            compression_distal,
            self._contact,
            chi2,
            self._load_s,
        )

    def _locate(
        self,
        nodes: CArray,
        s: Array,
        s_k: Array,
        x_k: CArray,
        t_k: CArray,
        y: list[float],
        v_white: list[float],
        v_bias: list[float],
    ) -> tuple[Array, Array, float, Array, Array]:
        """The load's point and its force: the weighted least squares for a force at every
        backbone node (the stations proximal of it see it, the distal ones do not), the tip
        kept unless another point fits better by ``LOCATE_CHI2`` (a load on the shaft's side).
        Returns the chosen fit's gain y → F, F, χ²/dof and the two variance vectors."""
        K = s_k.size
        vw, vb = np.array(v_white), np.array(v_bias)
        w = 1.0 / (vw + vb)
        yv = np.array(y)
        cand = np.flatnonzero(s > s_k[0] + 1e-9)  # a node beyond at least one station
        Pc = nodes[cand]
        near = s[cand][:, None] > s_k[None, :] + 1e-9  # (C, K): station k sees the load
        d = Pc[:, None] - x_k[None, :]  # (C, K) arm from each station to the load
        A = np.zeros((cand.size, 2 * K, 2))
        A[:, :K, 0] = np.where(near, d.imag, 0.0)
        A[:, :K, 1] = np.where(near, -d.real, 0.0)
        A[:, K:, 0] = np.where(near, t_k.real[None, :], 0.0)
        A[:, K:, 1] = np.where(near, t_k.imag[None, :], 0.0)
        Aw = A * w[None, :, None]
        N = np.einsum("cki,ckj->cij", Aw, A) + np.eye(2) * 1e-12
        b = np.einsum("cki,k->ci", Aw, yv)
        Fc = np.linalg.solve(N, b[..., None])[..., 0]
        chi2 = float(yv @ (w * yv)) - np.einsum("ci,ci->c", b, Fc)
        best = int(np.argmin(chi2))
        pick = cand.size - 1  # the tip
        if chi2[pick] - chi2[best] > LOCATE_CHI2:
            pick = best
        self._load_s = float(s[cand[pick]])
        G = np.linalg.solve(N[pick], Aw[pick].T)
        dof = max(1, 2 * K - 2)
        return G, Fc[pick], max(0.0, float(chi2[pick])) / dof, vw, vb
