"""Physics of the simulated testbed: what the real manipulator does with the motor set-points.

It differs from the controller's model where the paper says the real one does (§VI-B, §VI-C):

* **tendon friction** at the routing into the base (a lumped capstan wrap, ``entry_wrap_deg``)
  and along the guides: along each tendon the tension drops at every guide (every
  ``guide_spacing_mm``) by the capstan law T₂ = T₁ exp(−µ β z), β the wrap angle there (the
  backbone's bend over one guide spacing) and z ∈ [−1, 1] the direction of slip, which follows
  the motor travel by a Dahl model (dz/du = (1 − z sgn u̇)/δ): pulling in loses tension toward
  the tip, paying out gains it, and reversing passes through a stick zone — hysteresis;
* **curvature from the local tension**: the bending moment at a cross-section is Σ d × T(s) of
  the tendons through it (eqs. 26–28 with the local tension), so curvature varies guide to guide
  instead of being constant per segment;
* **tendon elasticity** with its own stiffness (``sim.tendon_stiffness_scale``);
* **FBG noise** and bias, through the FBG issue's synthetic strains.

Given the motor pull-ins u, the motor-side tensions are solved so that each tendon's path
shortening plus its stretch equals its pull-in (Newton, 4 × 4; a slack tendon holds zero
tension). The shape is exact arcs between guides, on a moving base (insertion q1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.fbg import synthetic_strains_ue
from core.params import Manipulator
from core.so3 import Array
from core.tendons import TendonModel

__all__ = ["SimTestbed", "TrueShape"]


@dataclass(frozen=True)
class TrueShape:
    """The simulated manipulator's real shape (base frame, insertion included)."""

    s_mm: Array  # (m,)
    points_mm: Array  # (m, 3)
    kappa_intervals: Array  # (n_int, 2) body curvature between guides
    tension_motor_N: Array  # (p,)
    tension_tip_N: Array  # (p,) at each tendon's termination
    q1_mm: float

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[-1], dtype=float)


class SimTestbed:
    """The true manipulator for one configuration; step it with motor pull-ins and insertion."""

    def __init__(self, manip: Manipulator, seed: int = 0, points_step_mm: float = 2.0) -> None:
        self.manip = manip
        sim = manip.sim
        self.mu = sim.friction_coefficient
        self.reversal_mm = sim.friction_reversal_mm
        self.entry_wrap_rad = math.radians(sim.entry_wrap_deg)
        self.routing_mm = sim.routing_length_mm
        self.tendon_model = TendonModel(manip)
        tm = self.tendon_model
        self.p = tm.arm.shape[0]
        self.arm = tm.arm  # (p, 2) moment per unit tension
        self.k_true = tm.stiffness_N_per_mm * sim.tendon_stiffness_scale
        self.k_model = tm.stiffness_N_per_mm
        self.pretension_N = tm.pretension_N
        ends = manip.segment_ends_mm
        self.tendon_end_mm = np.array([ends[k] for k in tm.seg_of_tendon])
        bounds = {0.0}
        start = 0.0
        for seg, end in zip(manip.segments, ends, strict=True):
            n = max(1, round((end - start) / seg.guide_spacing_mm))
            bounds.update(np.linspace(start, end, n + 1).tolist())
            start = end
        self.bounds = np.array(sorted(bounds))
        self.h = np.diff(self.bounds)
        mids = 0.5 * (self.bounds[1:] + self.bounds[:-1])
        seg_of_int = np.minimum(np.searchsorted(np.array(ends), mids), len(ends) - 1)
        self.EI = np.array(manip.segment_bending_stiffness_Nmm2())[seg_of_int]
        # tendon t runs through interval i when its termination is at or beyond the interval end
        self.active = self.tendon_end_mm[None, :] >= self.bounds[1:, None] - 1e-9  # (n_int, p)
        self.stations_mm = np.array(manip.fbg.stations_mm)
        self.station_interval = np.minimum(
            np.searchsorted(self.bounds, self.stations_mm, side="right") - 1, len(self.h) - 1
        )
        self.points_step_mm = points_step_mm
        self.rng = np.random.default_rng(seed)
        g = manip.fbg.grating_count
        self.bias_ue = self.rng.normal(0.0, sim.fbg_bias_ue, g) if sim.fbg_bias_ue else np.zeros(g)
        self.noise_ue = sim.fbg_noise_ue
        self.u = np.zeros(self.p)
        self.z = np.ones(self.p)  # pretensioning pulled every tendon in
        self.q1_mm = 0.0
        self._T_motor = np.full(self.p, self.pretension_N)
        self.unconverged = False
        self.worst_misfit_mm = 0.0  # largest pull-in misfit left by the solver so far
        self.shape = self._solve()

    # -- physics -------------------------------------------------------------------------------

    def _march(self, T_motor: Array) -> tuple[Array, Array, Array]:
        """Tension profile and curvature base → tip for motor-side tensions: (pull-in per tendon
        implied by them, curvature per interval (n_int, 2), tension at each termination)."""
        # the routing from the motor into the base: one lumped capstan wrap
        T_mot = [max(float(x), 0.0) for x in T_motor]
        T = [x * math.exp(-self.mu * self.entry_wrap_rad * self.z[t]) for t, x in enumerate(T_mot)]
        arm = self.arm
        p = self.p
        bend = [0.0] * p
        stretch = [0.0] * p
        kappa = np.zeros((len(self.h), 2))
        for i, h in enumerate(self.h):
            act = self.active[i]
            mx = my = 0.0
            for t in range(p):
                if act[t]:
                    mx += arm[t, 0] * T[t]
                    my += arm[t, 1] * T[t]
            kx, ky = mx / self.EI[i], my / self.EI[i]
            kappa[i] = (kx, ky)
            beta = math.hypot(kx, ky) * h  # wrap angle over this guide spacing
            for t in range(p):
                if act[t]:
                    bend[t] += h * (arm[t, 0] * kx + arm[t, 1] * ky)
                    stretch[t] += h * T[t]
                    if self.tendon_end_mm[t] > self.bounds[i + 1] + 1e-9:  # a guide, not the end
                        T[t] *= math.exp(-self.mu * beta * self.z[t])
        # K_t is the whole tendon's (routing + path): mean tension over its length
        pull = np.array(
            [
                bend[t]
                + (
                    (stretch[t] + self.routing_mm * T_mot[t])
                    / (self.tendon_end_mm[t] + self.routing_mm)
                    - self.pretension_N
                )
                / self.k_true[t]
                for t in range(p)
            ]
        )
        return pull, kappa, np.array(T)

    def _solve(self) -> TrueShape:
        """Motor-side tensions whose profile gives each tendon its commanded pull-in.

        A tendon either carries tension and takes exactly its pull-in (g = pull − u = 0), or is
        slack (T = 0, g ≥ 0: the motor paid out more than the path needs): the complementarity
        min(T, g) = 0, solved by semismooth Newton (finite-difference Jacobian, backtracking)."""
        T = self._T_motor.copy()

        def phi(x: Array) -> tuple[Array, Array]:
            g = self._march(x)[0] - self.u
            return np.minimum(x, g), g

        f, g = phi(T)
        norm = float(np.max(np.abs(f)))
        for _ in range(50):
            if norm < 1e-10:
                break
            Jg = np.empty((self.p, self.p))
            for t in range(self.p):
                dT = np.zeros(self.p)
                dT[t] = 1e-6 * max(1.0, T[t])
                Jg[:, t] = (self._march(T + dT)[0] - self.u - g) / dT[t]
            J = Jg.copy()
            on_T = g > T
            J[on_T] = 0.0
            J[on_T, on_T] = 1.0
            step = np.linalg.solve(J, -f)
            lam = 1.0
            while True:
                T_new = T + lam * step
                f_new, g_new = phi(T_new)
                n_new = float(np.max(np.abs(f_new)))
                if n_new < (1 - 1e-4 * lam) * norm or lam < 1e-4:
                    break
                lam *= 0.5
            T, f, g, norm = T_new, f_new, g_new, n_new
        T = np.maximum(T, 0.0)
        self.unconverged = norm >= 1e-6
        self.worst_misfit_mm = max(self.worst_misfit_mm, norm)
        self._T_motor = T
        _, kappa, T_tip = self._march(T)
        return self._shape(kappa, T, T_tip)

    def _shape(self, kappa: Array, T_motor: Array, T_tip: Array) -> TrueShape:
        n_sub = np.maximum(1, np.ceil(self.h / self.points_step_mm).astype(int))
        R = np.eye(3)
        p = np.array([0.0, 0.0, self.q1_mm])
        pts = [p.copy()]
        s = [0.0]
        for i, h in enumerate(self.h):
            hs = h / n_sub[i]
            kx, ky = kappa[i]
            w = np.array([kx, ky]) * hs
            th = math.hypot(w[0], w[1])
            A = math.sin(th) / th if th > 1e-12 else 1.0
            B = (1 - math.cos(th)) / th**2 if th > 1e-6 else 0.5
            Rs = np.array(
                [
                    [1 - B * w[1] ** 2, B * w[0] * w[1], A * w[1]],
                    [B * w[0] * w[1], 1 - B * w[0] ** 2, -A * w[0]],
                    [-A * w[1], A * w[0], 1 - B * th**2],
                ]
            )
            chord = hs * np.array([B * w[1], -B * w[0], A])
            for _ in range(n_sub[i]):
                p = p + R @ chord
                R = R @ Rs
                pts.append(p.copy())
                s.append(s[-1] + hs)
        return TrueShape(np.array(s), np.array(pts), kappa, T_motor, T_tip, self.q1_mm)

    # -- stepping --------------------------------------------------------------------------------

    def apply(self, pull_in_mm: Array, insertion_mm: float) -> TrueShape:
        """New motor pull-ins (mm, per tendon) and stage position; returns the new shape."""
        u = np.asarray(pull_in_mm, dtype=float)
        du = u - self.u
        step = np.abs(du) / self.reversal_mm
        sign = np.sign(du)
        # Dahl: z moves toward sgn(u̇) by |du|/δ of the remaining way (exact for piecewise
        # constant direction: z → sgn − (sgn − z) e^(−|du|/δ))
        self.z = np.where(sign != 0.0, sign - (sign - self.z) * np.exp(-step), self.z)
        self.u = u
        self.q1_mm = float(insertion_mm)
        self.shape = self._solve()
        return self.shape

    def station_curvature(self) -> Array:
        """(S, 2) body curvature at the FBG stations (the interval each lies in)."""
        return np.asarray(self.shape.kappa_intervals[self.station_interval], dtype=float)

    def strains_ue(self) -> Array:
        """What the interrogator would report now (µε, station-major), with noise and bias."""
        eps = synthetic_strains_ue(
            self.manip.fbg,
            self.station_curvature(),
            noise_ue=self.noise_ue,
            bias_ue=self.bias_ue,
            rng=self.rng,
        )
        return np.asarray(eps[0], dtype=float)
