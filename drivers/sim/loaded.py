"""The simulated testbed's statics under external loads: contact with compliant environments
and probe forces at the tip (core/contact.py), with the tendon friction of drivers/sim/testbed.

The backbone is a planar Kirchhoff rod (bends about y; no shear, no axial strain in the shape:
E·A ≫ the loads). At a cross-section s its bending moment is the tendons' (eqs. 26–28 with the
local tension, as in free space) plus that of every external force distal of s,

    M_y(s) = Σ_t d_t T_t(s) + Σ_{s_j > s} [(p_j − p(s)) × F_j]_y,      κ_y(s) = M_y(s) / EI,

so the moment carried from the loads obeys dM/ds = −[p′ × n(s)]_y, n(s) = Σ_{s_j > s} F_j.
The march runs base → tip in sub-steps of the testbed's output grid (≤ 2 mm: a midpoint rule,
exact arcs per sub-step), from an unknown base moment m₀ that the solve fixes by the free tip
(M = 0 past the last load): a shooting method, exact in the large-deflection regime
(FL³/3EI is 50 mm at 0.2 N on this backbone).

Each environment pushes at its deepest backbone point with f = max(0, k δ + c δ̇) along its
normal; the forces, m₀ and the motor-side tensions are one semismooth Newton solve (finite-
difference Jacobian), and the contact points are chosen again from the solved shape until they
stay put. The axial force in the backbone, N(s) = n(s)·t(s) − Σ_t T_t(s) (tension positive: the
tendons compress it), gives the FBG stations' ε₀ = N / E·A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from core.contact import Contact, ExternalLoads
from core.errors import ParameterError
from core.so3 import Array

if TYPE_CHECKING:
    from drivers.sim.testbed import SimTestbed

__all__ = ["LoadedMarch", "LoadedSolver"]


@dataclass
class LoadedMarch:
    """One march under loads (base → tip)."""

    pull_mm: Array  # (p,) pull-in implied per tendon
    moment_end_Nmm: float  # the moment left past the last load (0 at equilibrium)
    x_mm: Array  # (n_sub + 1,) node positions relative to the base
    z_mm: Array
    kappa_sub: Array  # (n_sub,) body κ_y of each sub-step
    heading_mid: Array  # (n_sub,) tangent angle from +z toward +x at each sub-step's middle
    n_sub: Array  # (n_sub, 2) external force resultant distal of each sub-step (x, z)
    tension_sum_int: Array  # (n_int,) Σ tension of the tendons through each interval
    tension_tip_N: Array  # (p,)


class LoadedSolver:
    """Equilibrium of one :class:`SimTestbed` under :class:`ExternalLoads` (planar)."""

    def __init__(self, tb: SimTestbed, loads: ExternalLoads) -> None:
        if np.any(np.abs(tb.arm[:, 0]) > 1e-12):
            raise ParameterError(
                "environment", "contact and tip loads need a planar testbed (tendons bending x–z)"
            )
        self.tb = tb
        self.loads = loads
        self.shaft_radius_mm = 0.5 * max(layer.outer_diameter_mm for layer in tb.manip.backbone)
        n_int = len(tb.h)
        self._subs: list[list[float]] = [[] for _ in range(n_int)]
        for i, h in zip(tb._sub_interval.tolist(), tb._sub_h.tolist(), strict=True):
            self._subs[i].append(h)
        self.n_nodes = tb._sub_h.size + 1
        self.m0 = 0.0  # the last solve's base moment (warm start)
        self.forces = np.zeros(len(loads.environments))
        self._nodes = [self.n_nodes - 1] * len(loads.environments)
        self._normals = [(0.0, 0.0)] * len(loads.environments)
        self._depth_prev: list[float | None] = [None] * len(loads.environments)
        self._t_prev: float | None = None
        self.contacts: tuple[Contact, ...] = ()

    # -- the march ------------------------------------------------------------------------------

    def march(
        self, T_motor: Array, m0: float, node_loads: dict[int, tuple[float, float]]
    ) -> LoadedMarch:
        tb = self.tb
        mu = tb.mu
        T_mot = [max(float(x), 0.0) for x in T_motor]
        ay = tb._arm_y
        p = tb.p
        z = tb.z.tolist()
        distributed = tb.distributed
        old = tb._profile
        if distributed:
            wrap = math.exp(mu * tb.entry_wrap_rad)
            T = [min(max(old[0][t], x / wrap), x * wrap) for t, x in enumerate(T_mot)]
        else:
            T = [x * math.exp(-mu * tb.entry_wrap_rad * z[t]) for t, x in enumerate(T_mot)]
        profile = [T.copy()] if distributed else old
        nx = sum(f[0] for f in node_loads.values())
        nz = sum(f[1] for f in node_loads.values())
        M = m0
        psi = x = zz = 0.0
        xs, zs = [0.0], [0.0]
        kap: list[float] = []
        heads: list[float] = []
        ns: list[tuple[float, float]] = []
        tsum: list[float] = []
        bend = [0.0] * p
        stretch = [0.0] * p
        node = 0
        for i, (h_int, EI, act, guide) in enumerate(tb._intervals):
            mt = 0.0
            for t in act:
                mt += ay[t] * T[t]
            tsum.append(sum(T[t] for t in act))
            beta = ksum = 0.0
            for h in self._subs[i]:
                # midpoint rule: the moment half-way, predicted with the start's curvature
                k0 = (mt + M) / EI
                hq = psi + 0.25 * k0 * h
                Mm = M - 0.5 * h * (math.cos(hq) * nx - math.sin(hq) * nz)
                k = (mt + Mm) / EI
                dpsi = k * h
                half = 0.5 * dpsi
                mid = psi + half
                c = h * (math.sin(half) / half if abs(half) > 1e-8 else 1.0 - half * half / 6.0)
                dx, dz = c * math.sin(mid), c * math.cos(mid)
                M -= dz * nx - dx * nz
                psi += dpsi
                x += dx
                zz += dz
                beta += abs(dpsi)
                ksum += dpsi
                kap.append(k)
                heads.append(mid)
                ns.append((nx, nz))
                node += 1
                xs.append(x)
                zs.append(zz)
                f = node_loads.get(node)
                if f is not None:  # passing the load's point: it is no longer distal
                    nx -= f[0]
                    nz -= f[1]
            # the tendon's path shortening over the interval is ∫ d κ ds = d Σ κ h of its subs
            for t in act:
                bend[t] += ay[t] * ksum
                stretch[t] += h_int * T[t]
            tb._past_guide(i, act, guide, T, beta, z, profile)
        tb._march_profile = profile
        pull = tb._pull_in(bend, stretch, T_mot)
        return LoadedMarch(
            pull,
            M,
            np.array(xs),
            np.array(zs),
            np.array(kap),
            np.array(heads),
            np.array(ns),
            np.array(tsum),
            np.array(T),
        )

    # -- the solve ------------------------------------------------------------------------------

    def _node_loads(self, forces: Array, t_s: float) -> dict[int, tuple[float, float]]:
        out: dict[int, tuple[float, float]] = {}
        fx, fz = self.loads.tip_loads.at(t_s)
        if fx or fz:
            out[self.n_nodes - 1] = (fx, fz)
        for j, f in enumerate(forces.tolist()):
            if f <= 0.0:
                continue
            n = self._nodes[j]
            nx, nz = self._normals[j]
            a = out.get(n, (0.0, 0.0))
            out[n] = (a[0] + f * nx, a[1] + f * nz)
        return out

    def _contact_residual(self, m: LoadedMarch, forces: Array, t_s: float, dt: float) -> Array:
        q1 = self.tb.q1_mm
        r = np.empty(forces.size)
        for j, env in enumerate(self.loads.environments):
            n = self._nodes[j]
            d = float(
                env.depths(m.x_mm[n : n + 1], m.z_mm[n : n + 1] + q1, t_s, self.shaft_radius_mm)[0]
            )
            prev = self._depth_prev[j]
            rate = (d - prev) / dt if (prev is not None and dt > 0) else 0.0
            f = env.stiffness_N_per_mm * d + env.damping_N_s_per_mm * rate
            r[j] = forces[j] - max(0.0, f if d > 0.0 else 0.0)
        return r

    def _choose_points(self, m: LoadedMarch, t_s: float) -> bool:
        """Each environment's deepest node and its normal there; True if any changed."""
        q1 = self.tb.q1_mm
        changed = False
        for j, env in enumerate(self.loads.environments):
            d = env.depths(m.x_mm[1:], m.z_mm[1:] + q1, t_s, self.shaft_radius_mm)
            n = int(np.argmax(d)) + 1
            nrm = env.normal_at(float(m.x_mm[n]), float(m.z_mm[n] + q1), t_s)
            if n != self._nodes[j] or math.dist(nrm, self._normals[j]) > 1e-6:
                changed = True
            self._nodes[j], self._normals[j] = n, nrm
        return changed

    def solve(self, T_start: Array, t_s: float) -> tuple[Array, LoadedMarch]:
        """Motor tensions, base moment and contact forces at equilibrium for the testbed's
        pull-ins ``tb.u`` at time ``t_s``; returns the motor tensions and the march."""
        tb = self.tb
        p = tb.p
        dt = 0.0 if self._t_prev is None else t_s - self._t_prev
        X = np.concatenate([np.asarray(T_start, float), [self.m0], self.forces])
        m = self.march(X[:p], float(X[p]), self._node_loads(X[p + 1 :], t_s))
        self._choose_points(m, t_s)

        def residual(X: Array) -> tuple[Array, Array, LoadedMarch]:
            T, m0, f = X[:p], float(X[p]), X[p + 1 :]
            mm = self.march(T, m0, self._node_loads(f, t_s))
            g = mm.pull_mm - tb.u
            res = np.concatenate(
                [np.minimum(T, g), [mm.moment_end_Nmm], self._contact_residual(mm, f, t_s, dt)]
            )
            return res, g, mm

        norm = math.inf
        for _outer in range(6):
            res, _, m = residual(X)
            norm = float(np.max(np.abs(res)))
            for _ in range(60):
                if norm < 1e-9:
                    break
                J = np.empty((X.size, X.size))
                for k in range(X.size):
                    dX = np.zeros(X.size)
                    dX[k] = 1e-6 * max(1.0, abs(X[k]))
                    rk, _, _ = residual(X + dX)
                    J[:, k] = (rk - res) / dX[k]
                try:
                    step = np.linalg.solve(J, -res)
                except np.linalg.LinAlgError:
                    step = np.linalg.lstsq(J, -res, rcond=None)[0]
                lam = 1.0
                while True:
                    Xn = X + lam * step
                    Xn[p + 1 :] = np.maximum(Xn[p + 1 :], 0.0)
                    rn, _, mn = residual(Xn)
                    nn = float(np.max(np.abs(rn)))
                    if nn < (1 - 1e-4 * lam) * norm or lam < 1e-4:
                        break
                    lam *= 0.5
                X, res, m, norm = Xn, rn, mn, nn
            if not self._choose_points(m, t_s):
                break
        tb.unconverged = norm >= 1e-6
        tb.worst_misfit_mm = max(tb.worst_misfit_mm, norm)
        X[:p] = np.maximum(X[:p], 0.0)
        self.m0 = float(X[p])
        self.forces = X[p + 1 :].copy()
        m = self.march(X[:p], self.m0, self._node_loads(self.forces, t_s))
        q1 = tb.q1_mm
        contacts = []
        for j, env in enumerate(self.loads.environments):
            n = self._nodes[j]
            d = float(
                env.depths(m.x_mm[n : n + 1], m.z_mm[n : n + 1] + q1, t_s, self.shaft_radius_mm)[0]
            )
            self._depth_prev[j] = d
            f = float(self.forces[j])
            if f > 0.0:
                nx, nz = self._normals[j]
                contacts.append(
                    Contact(
                        env.name or f"environment {j}",
                        float(tb._sub_s[n]),
                        (float(m.x_mm[n]), float(m.z_mm[n] + q1)),
                        (f * nx, f * nz),
                        d,
                    )
                )
        fx, fz = self.loads.tip_loads.at(t_s)
        if fx or fz:
            L = float(tb._sub_s[-1])
            contacts.append(
                Contact("tip load", L, (float(m.x_mm[-1]), float(m.z_mm[-1] + q1)), (fx, fz), 0.0)
            )
        self.contacts = tuple(contacts)
        self._t_prev = t_s
        return X[:p].copy(), m
