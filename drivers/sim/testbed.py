"""Physics of the simulated testbed: what the real manipulator does with the motor set-points.

It differs from the controller's model where the paper says the real one does (§VI-B, §VI-C):

* **tendon friction** at the routing into the base (a lumped capstan wrap, ``entry_wrap_deg``)
  and along the guides (every ``guide_spacing_mm``, β the wrap angle there: the backbone's bend
  over one guide spacing). Coulomb's capstan law bounds the tension ratio across each guide,
  T₁ e^(−µβ) ≤ T₂ ≤ T₁ e^(µβ): pulling in loses tension toward the tip, paying out gains it.
  ``sim.friction_model`` says how the guides remember the motion:

  - ``"lumped"`` (the default, the calibration the shipped figures were measured on): one
    slip direction z ∈ [−1, 1] per tendon for all its guides at once, which follows the motor
    travel by a Dahl model (dz/du = (1 − z sgn u̇)/δ, δ ``friction_reversal_mm``),
    T₂ = T₁ exp(−µ β z). On a reversal z turns at the tip guides as soon as at the motor,
    which moves a strongly bent tip 3–4° the *old* way before it turns (the stuck part's
    tension rises with nothing to raise it): an artefact of lumping;
  - ``"distributed"``: each guide sticks or slips on its own. A guide whose old tension lies
    inside the bounds its neighbour toward the motor sets sticks and keeps it; one outside
    slips to the bound: T₂ = clamp(T₂_old, T₁ e^(−µβ), T₁ e^(µβ)), marched from the motor, the
    profile kept from tick to tick. That is the tendon-sheath model of Kaneko et al. (1991;
    Do et al., Mechatronics 2014): on a reversal the slip front runs from the motor toward
    the tip, the tip holds until it arrives (the backlash, a dead band) and then moves the new
    way, never the old way. Not the default: with it the closed loop is worse on drawn paths
    (docs/measurements.md, "Friction models");
* **curvature from the local tension**: the bending moment at a cross-section is Σ d × T(s) of
  the tendons through it (eqs. 26–28 with the local tension), so curvature varies guide to guide
  instead of being constant per segment;
* **tendon elasticity** with its own stiffness (``sim.tendon_stiffness_scale``);
* **FBG noise** and bias on the strains of eq. (37) (the FBG issue's forward model).

Given the motor pull-ins u, the motor-side tensions are solved so that each tendon's path
shortening plus its stretch equals its pull-in (Newton, 4 × 4; a slack tendon holds zero
tension). The shape is exact arcs between guides, on a moving base (insertion q1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.contact import Contact, ExternalLoads
from core.fbg import StationFit
from core.fbg.integrate import arc_chain
from core.params import Manipulator
from core.so3 import Array
from core.tendons import TendonModel, dahl_slip, guide_bounds_mm
from drivers.sim.loaded import LoadedSolver
from drivers.sim.tension_kernel import LumpedSolve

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
    station_kappa: Array  # (S, 2) body curvature at the FBG stations, 1/mm
    #: (S,) axial strain at the stations, µε: N / E·A, N = n·t − Σ T (the tendons compress it)
    station_axial_ue: Array
    #: the external forces on it (the simulated force sensor's truth), base frame
    contacts: tuple[Contact, ...] = ()

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[-1], dtype=float)

    @property
    def contact_force_N(self) -> Array:
        """(3,) the sum of the external forces on the backbone (base frame, N)."""
        f = np.zeros(3)
        for c in self.contacts:
            f[0] += c.force_N[0]
            f[2] += c.force_N[1]
        return f


class SimTestbed:
    """The true manipulator for one configuration; step it with motor pull-ins and insertion."""

    def __init__(
        self,
        manip: Manipulator,
        seed: int = 0,
        points_step_mm: float = 2.0,
        loads: ExternalLoads | None = None,
    ) -> None:
        """``loads``: compliant environments and tip probe loads (drivers/sim/loaded.py); with
        none, the free-space statics below."""
        self.manip = manip
        sim = manip.sim
        self.mu = sim.friction_coefficient
        self.reversal_mm = sim.friction_reversal_mm
        self.distributed = sim.friction_model == "distributed"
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
        self.bounds = guide_bounds_mm(manip)
        self.h = np.diff(self.bounds)
        mids = 0.5 * (self.bounds[1:] + self.bounds[:-1])
        seg_of_int = np.minimum(np.searchsorted(np.array(ends), mids), len(ends) - 1)
        self.EI = np.array(manip.segment_bending_stiffness_Nmm2())[seg_of_int]
        # tendon t runs through interval i when its termination is at or beyond the interval end
        self.active = self.tendon_end_mm[None, :] >= self.bounds[1:, None] - 1e-9  # (n_int, p)
        # the march runs on plain lists: (h, EI, tendons through it, tendon passes a guide there)
        self._arm_x, self._arm_y = self.arm[:, 0].tolist(), self.arm[:, 1].tolist()
        self._intervals = [
            (
                float(self.h[i]),
                float(self.EI[i]),
                [t for t in range(self.p) if self.active[i, t]],
                [bool(self.tendon_end_mm[t] > self.bounds[i + 1] + 1e-9) for t in range(self.p)],
            )
            for i in range(len(self.h))
        ]
        self.stations_mm = np.array(manip.fbg.stations_mm)
        self.station_interval = np.minimum(
            np.searchsorted(self.bounds, self.stations_mm, side="right") - 1, len(self.h) - 1
        )
        self.points_step_mm = points_step_mm
        n_sub = np.maximum(1, np.ceil(self.h / points_step_mm).astype(int))
        self._sub_interval = np.repeat(np.arange(len(self.h)), n_sub)
        self._sub_h = np.repeat(self.h / n_sub, n_sub)
        self._sub_s = np.concatenate([[0.0], np.cumsum(self._sub_h)])
        self._fit = StationFit(manip.fbg)
        self._EA_N = manip.backbone_axial_stiffness_N
        self.station_sub = np.minimum(
            np.searchsorted(self._sub_s, self.stations_mm, side="right") - 1, self._sub_h.size - 1
        )
        self._tsum: list[float] | Array = []
        self.t_s = 0.0
        self.rng = np.random.default_rng(seed)
        g = manip.fbg.grating_count
        self.bias_ue = self.rng.normal(0.0, sim.fbg_bias_ue, g) if sim.fbg_bias_ue else np.zeros(g)
        self.noise_ue = sim.fbg_noise_ue
        self.u = np.zeros(self.p)
        self.z = np.ones(self.p)  # pretensioning pulled every tendon in
        # "distributed": each interval's tension per tendon as the last tick left it (zero: the
        # pretensioning pulled every tendon in from slack, so every guide slips the pulling way)
        self._profile = [[0.0] * self.p for _ in range(len(self.h))]
        self._march_profile: list[list[float]] = self._profile
        self.q1_mm = 0.0
        self._T_motor = np.full(self.p, self.pretension_N)
        self._Jg: Array | None = None  # ∂(pull-in)/∂(motor tension) of the last solve
        self.unconverged = False
        self.worst_misfit_mm = 0.0  # largest pull-in misfit left by the solver so far
        self._loaded: LoadedSolver | None = None
        #: reuse the solve's last march (exact; False marches again, as it did: the tests
        #: compare the two bit for bit)
        self.reuse_marches = True
        #: the tension solve's tolerance on each tendon's pull-in, mm (10 nm: the runs'; the
        #: testbed preview takes a looser one, drivers/sim/closed_loop.py)
        self.tol_mm = 1e-8
        #: start each solve from the last two answers' extrapolation (the testbed preview's;
        #: the runs start from the last answer, as they always did)
        self.extrapolate = False
        self._T_before: Array | None = None
        self._start: tuple[Array, Array] | None = None
        #: the compiled tension solve (drivers/sim/tension_kernel.py; the testbed preview's:
        #: lumped friction, free space); None: this module's Python solve, as the runs take
        self.kernel: LumpedSolve | None = None
        self.set_loads(loads, solve=False)
        self.shape = self._solve()

    def set_loads(self, loads: ExternalLoads | None, solve: bool = True) -> None:
        """What the shaft can touch from now on (None or empty: free space again)."""
        self._loaded = LoadedSolver(self, loads) if loads is not None and not loads.empty else None
        if solve:
            self.shape = self._solve()

    @property
    def loaded(self) -> bool:
        """Whether external loads are set."""
        return self._loaded is not None

    @property
    def time_varying(self) -> bool:
        """Whether the shape moves with time, not only with the motors (core/contact.py)."""
        return self._loaded is not None and self._loaded.loads.time_varying

    # -- physics -------------------------------------------------------------------------------

    def _march(self, T_motor: Array, keep: bool = False) -> tuple[Array, Any, Any]:
        """Tension profile and curvature base → tip for motor-side tensions: (pull-in per tendon
        implied by them, curvature per interval (n_int, 2), tension at each termination).
        ``keep``: also keep Σ tension through each interval (``_tsum``: the shaft's compression)."""
        mu = self.mu
        T_mot = [max(float(x), 0.0) for x in T_motor]
        p = self.p
        bend = [0.0] * p
        stretch = [0.0] * p
        kap: list[tuple[float, float]] = []
        distributed = self.distributed
        old = self._profile
        z = self.z.tolist()
        if distributed:
            # each guide sticks (keeps its old tension) or slips to the capstan bound its
            # neighbour toward the motor sets; the routing into the base is the first guide
            wrap = math.exp(mu * self.entry_wrap_rad)
            T = [min(max(old[0][t], x / wrap), x * wrap) for t, x in enumerate(T_mot)]
        else:  # one Dahl slip direction per tendon for every guide
            T = [x * math.exp(-mu * self.entry_wrap_rad * z[t]) for t, x in enumerate(T_mot)]
        profile = [T.copy()] if distributed else old
        tsum: list[float] = []
        # the interval loop, inlined (the same operations in the same order)
        self._march_intervals(T, bend, stretch, kap, tsum, profile, keep, z)
        self._march_profile = profile
        if keep:
            self._tsum = tsum
        # the curvatures and the tip tensions as lists: arrays are made only of the answer's
        # (the solve marches ~5 times a tick and reads the pull-ins alone)
        return self._pull_in(bend, stretch, T_mot), kap, T

    def _march_intervals(
        self,
        T: list[float],
        bend: list[float],
        stretch: list[float],
        kap: list[tuple[float, float]],
        tsum: list[float],
        profile: list[list[float]],
        keep: bool,
        z: list[float],
    ) -> None:
        """:meth:`_march`'s interval loop with :meth:`_past_guide` inlined (slip or stick,
        distributed; the Dahl-weighted capstan ratio, lumped): the same arithmetic in the same
        order (bit for bit: tests/test_fbg_sensing.py), without a call per interval (the
        preview marches ~5 times a tick, 10–20 intervals each)."""
        if not self.distributed:
            self._march_lumped(T, bend, stretch, kap, tsum, keep, z)
            return
        mu, old = self.mu, self._profile
        ax, ay = self._arm_x, self._arm_y
        n_old = len(old)
        exp, hypot = math.exp, math.hypot
        for i, (h, EI, act, guide) in enumerate(self._intervals):
            mx = my = ts = 0.0
            for t in act:
                Tt = T[t]
                ts += Tt
                mx += ax[t] * Tt
                my += ay[t] * Tt
            if keep:
                tsum.append(ts)
            kx, ky = mx / EI, my / EI
            kap.append((kx, ky))
            beta = hypot(kx, ky) * h  # wrap angle over this guide spacing
            for t in act:
                bend[t] += h * (ax[t] * kx + ay[t] * ky)
                stretch[t] += h * T[t]
            g = exp(mu * beta)  # capstan ratio over this guide
            for t in act:
                if guide[t]:  # else the tendon's end, not a guide
                    Tt = T[t]
                    T[t] = min(max(old[i + 1][t], Tt / g), Tt * g)
            if i + 1 < n_old:
                profile.append(T.copy())

    def _march_lumped(
        self,
        T: list[float],
        bend: list[float],
        stretch: list[float],
        kap: list[tuple[float, float]],
        tsum: list[float],
        keep: bool,
        z: list[float],
    ) -> None:
        mu = self.mu
        ax, ay = self._arm_x, self._arm_y
        exp, hypot = math.exp, math.hypot
        for h, EI, act, guide in self._intervals:
            mx = my = ts = 0.0
            for t in act:
                Tt = T[t]
                ts += Tt
                mx += ax[t] * Tt
                my += ay[t] * Tt
            if keep:
                tsum.append(ts)
            kx, ky = mx / EI, my / EI
            kap.append((kx, ky))
            beta = hypot(kx, ky) * h  # wrap angle over this guide spacing
            for t in act:
                bend[t] += h * (ax[t] * kx + ay[t] * ky)
                stretch[t] += h * T[t]
            for t in act:
                if guide[t]:
                    T[t] *= exp(-mu * beta * z[t])

    def _past_guide(
        self,
        i: int,
        act: list[int],
        guide: list[bool],
        T: list[float],
        beta: float,
        z: list[float],
        profile: list[list[float]],
    ) -> None:
        """The tensions ``T`` of interval ``i``'s tendons past the guide at its end, in place
        (β the wrap over the interval): slip or stick (``distributed``, the new profile kept in
        ``profile``) or the Dahl-weighted capstan ratio (``lumped``)."""
        mu, old = self.mu, self._profile
        if self.distributed:
            g = math.exp(mu * beta)  # capstan ratio over this guide
            for t in act:
                if guide[t]:  # else the tendon's end, not a guide
                    T[t] = min(max(old[i + 1][t], T[t] / g), T[t] * g)
            if i + 1 < len(old):
                profile.append(T.copy())
        else:
            for t in act:
                if guide[t]:
                    T[t] *= math.exp(-mu * beta * z[t])

    def _pull_in(self, bend: list[float], stretch: list[float], T_mot: list[float]) -> Array:
        """Each tendon's pull-in implied by its path shortening ``bend`` and its stretch
        (∫ T ds over the path ``stretch``, the routing at the motor tension): K_t is the whole
        tendon's (routing + path), so the stretch is its mean tension's."""
        return np.array(
            [
                bend[t]
                + (
                    (stretch[t] + self.routing_mm * T_mot[t])
                    / (self.tendon_end_mm[t] + self.routing_mm)
                    - self.pretension_N
                )
                / self.k_true[t]
                for t in range(self.p)
            ]
        )

    def _solve(self) -> TrueShape:
        """Motor-side tensions whose profile gives each tendon its commanded pull-in.

        A tendon either carries tension and takes exactly its pull-in (g = pull − u = 0), or is
        slack (T = 0, g ≥ 0: the motor paid out more than the path needs): the complementarity
        min(T, g) = 0, solved by semismooth Newton (finite-difference Jacobian, backtracking).
        The last solve's Jacobian is tried first (chord steps: the state moves little from one
        tick to the next); a fresh one is taken as soon as a chord step does not contract.
        Under external loads the solve is :class:`~drivers.sim.loaded.LoadedSolver`'s."""
        if self._loaded is not None:
            return self._solve_loaded()
        T = self._T_motor.copy()
        if self.extrapolate and self._T_before is not None:
            # the preview's: start from the last two answers' line (the solution moves smoothly
            # from tick to tick: one Newton step fewer, to its looser tolerance)
            T = np.maximum(2.0 * T - self._T_before, 0.0)
        self._T_before = self._T_motor
        if self.kernel is not None and not self.distributed:
            shape = self._solve_compiled(T)
            if shape is not None:
                return shape
        # the march of the point last evaluated (its inputs and all it gives): the solve's end
        # takes it instead of marching its answer again, and the next tick's solve starts from
        # it (exact: with the guides' profile it left, a distributed march of the same tensions
        # gives the same, bit for bit: each guide's tension is already within its bounds)
        last: list[Any] = []

        def phi(x: Array) -> tuple[Array, Array]:
            pull, kappa, T_tip = self._march(x, keep=True)
            last[:] = [np.maximum(x, 0.0), pull, kappa, T_tip, self._march_profile, self._tsum]
            g = pull - self.u
            return np.minimum(x, g), g

        start = self._start if self.reuse_marches else None
        if start is not None and np.array_equal(start[0], np.maximum(T, 0.0)):
            g = start[1] - self.u
            f = np.minimum(T, g)
        else:
            f, g = phi(T)
        norm = float(np.abs(f).max())
        Jg = self._Jg
        for _ in range(50):
            if norm < self.tol_mm:  # mm of pull-in (10 nm by default)
                break
            fresh = Jg is None
            if Jg is None:
                Jg = np.empty((self.p, self.p))
                for t in range(self.p):
                    dT = np.zeros(self.p)
                    dT[t] = 1e-6 * max(1.0, T[t])
                    Jg[:, t] = (self._march(T + dT)[0] - self.u - g) / dT[t]
            J = Jg.copy()
            on_T = g > T
            J[on_T] = 0.0
            J[on_T, on_T] = 1.0
            try:
                step = np.linalg.solve(J, -f)
            except np.linalg.LinAlgError:
                if not fresh:
                    Jg = None  # stale and singular here: take a fresh one
                    continue
                step = np.linalg.lstsq(J, -f, rcond=None)[0]
            lam = 1.0
            while True:
                T_new = T + lam * step
                f_new, g_new = phi(T_new)
                n_new = float(np.abs(f_new).max())
                if not fresh and n_new > 0.2 * norm:
                    break  # the old Jacobian does not contract well: take a fresh one
                if n_new < (1 - 1e-4 * lam) * norm or lam < 1e-4:
                    break
                lam *= 0.5
            if not fresh and n_new > 0.2 * norm:
                Jg = None
                if n_new >= norm:
                    continue  # reject the chord step
            T, f, g, norm = T_new, f_new, g_new, n_new
        self._Jg = Jg
        T = np.maximum(T, 0.0)
        self.unconverged = norm >= max(1e-6, 10.0 * self.tol_mm)
        self.worst_misfit_mm = max(self.worst_misfit_mm, norm)
        self._T_motor = T
        if self.reuse_marches and last and np.array_equal(last[0], T):
            _, pull, kappa, T_tip, self._march_profile, self._tsum = last
        else:
            pull, kappa, T_tip = self._march(T, keep=True)
        self._profile = self._march_profile  # what the guides hold until the next tick
        # the next solve's first point: valid while nothing but the commands changes (a
        # distributed march does not read the Dahl state; the loaded solver marches its own)
        self._start = (T.copy(), pull) if self.distributed else None
        return self._shape(np.array(kappa), T, np.array(T_tip))

    def _solve_compiled(self, T: Array) -> TrueShape | None:
        """:meth:`_solve` by the compiled kernel from ``T``; None when a fresh Jacobian was
        singular (the Python solve takes that tick: its least-squares step)."""
        assert self.kernel is not None
        out = self.kernel(T, self.u, self.z, self._Jg, self.tol_mm)
        if out is None:
            return None
        T, self._Jg, norm, kappa, T_tip, tsum = out
        self.unconverged = norm >= max(1e-6, 10.0 * self.tol_mm)
        self.worst_misfit_mm = max(self.worst_misfit_mm, norm)
        self._T_motor = T
        self._tsum = tsum
        self._start = None
        return self._shape(kappa, T, T_tip)

    def _solve_loaded(self) -> TrueShape:
        """The equilibrium under the external loads (drivers/sim/loaded.py)."""
        assert self._loaded is not None
        T, m = self._loaded.solve(self._T_motor, self.t_s)
        self._start = None  # its profile is the loaded solver's
        self._T_motor = T
        self._profile = self._march_profile
        pts = np.zeros((m.x_mm.size, 3))
        pts[:, 0] = m.x_mm
        pts[:, 2] = m.z_mm + self.q1_mm
        kh = m.kappa_sub * self._sub_h
        kappa = np.zeros((self.h.size, 2))
        kappa[:, 1] = np.bincount(self._sub_interval, kh, minlength=self.h.size) / self.h
        # at the stations themselves: the sub-steps' midpoint values interpolated (a station
        # lies inside a guide interval, where the moment is linear in s)
        j = self.station_sub
        mid = self._sub_s[:-1] + 0.5 * self._sub_h
        st_kappa = np.zeros((j.size, 2))
        st_kappa[:, 1] = np.interp(self.stations_mm, mid, m.kappa_sub)
        head = np.interp(self.stations_mm, mid, m.heading_mid)
        N = m.n_sub[j, 0] * np.sin(head) + m.n_sub[j, 1] * np.cos(head)
        N = N - m.tension_sum_int[self.station_interval]
        return TrueShape(
            self._sub_s,
            pts,
            kappa,
            T,
            m.tension_tip_N,
            self.q1_mm,
            st_kappa,
            N / self._EA_N * 1e6,
            self._loaded.contacts,
        )

    def _shape(self, kappa: Array, T_motor: Array, T_tip: Array) -> TrueShape:
        """Exact arcs between guides, sub-stepped for the output points (batched)."""
        if np.max(np.abs(kappa[:, 0])) < 1e-12:  # 1/mm: in-plane to well under a nanometre
            pts = self._planar_points(kappa[:, 1])
        else:
            w = kappa[self._sub_interval] * self._sub_h[:, None]  # rotation vector per sub-step
            pts = arc_chain(w[None], self._sub_h)[0][0]
        pts[:, 2] += self.q1_mm
        compression = np.array(self._tsum)[self.station_interval]
        return TrueShape(
            self._sub_s,
            pts,
            kappa,
            T_motor,
            T_tip,
            self.q1_mm,
            kappa[self.station_interval],
            -compression / self._EA_N * 1e6,
        )

    def _planar_points(self, kappa_y: Array) -> Array:
        """The same exact arcs when every bend is about the body y axis (the x–z plane): each
        sub-step's chord h·sinc(φ/2) at the heading halfway through its turn φ = κ h, summed
        as complex numbers z + i x (4× faster than the rotation products)."""
        h = self._sub_h
        phi = kappa_y[self._sub_interval] * h
        half = 0.5 * phi
        heading = np.cumsum(phi) - half  # the tangent's angle from +z toward +x, mid-step
        safe = np.where(half == 0.0, 1.0, half)
        sinc = np.where(np.abs(half) > 1e-8, np.sin(half) / safe, 1.0 - half * half / 6.0)
        c = np.concatenate([[0j], np.cumsum(h * sinc * np.exp(1j * heading))])
        pts = np.zeros((c.size, 3))
        pts[:, 0] = c.imag
        pts[:, 2] = c.real
        return pts

    # -- stepping --------------------------------------------------------------------------------

    def apply(self, pull_in_mm: Array, insertion_mm: float, t_s: float | None = None) -> TrueShape:
        """New motor pull-ins (mm, per tendon) and stage position; returns the new shape.
        ``t_s``: the time (s) the external loads move and vary by (default: unchanged)."""
        if t_s is not None:
            self.t_s = float(t_s)
        u = np.asarray(pull_in_mm, dtype=float)
        self.z = dahl_slip(self.z, u - self.u, self.reversal_mm)
        self.u = u
        self.q1_mm = float(insertion_mm)
        self.shape = self._solve()
        return self.shape

    def station_curvature(self) -> Array:
        """(S, 2) body curvature at the FBG stations (the interval each lies in)."""
        return np.asarray(self.shape.station_kappa, dtype=float)

    def strains_ue(self) -> Array:
        """What the interrogator would report now (µε, station-major), with noise and bias:
        bending (eq. 37) and the axial strain of the shaft's compression."""
        eps = self._fit.strains_from_curvature_ue(
            self.station_curvature()[None], self.shape.station_axial_ue[None]
        )
        eps = eps[0] + self.bias_ue
        if self.noise_ue > 0.0:
            eps = eps + self.rng.normal(0.0, self.noise_ue, eps.shape)
        return np.asarray(eps, dtype=float)
