"""Model-based shape and tip-force estimate from FBG curvatures (beyond the paper).

The unknown loads θ are the actuation moments at each segment end (body x and y, or body y only
when ``model_planar``; the tendons end there, eqs. 21–26) and a tip force (base x, y, z, or x and
z). The rigid-link statics of §II (eqs. 7–9) gives the joint rotations a(θ); the model's body
curvature at the stations is κ = H a (:meth:`Chain.curvature_weights`). The fit is the MAP
estimate

    min_θ  Σ_k (κ_k^meas − H_k a(θ))ᵀ Σ_κ⁻¹ (…)  +  θᵀ P θ,     r(a, θ) = 0,

with Σ_κ the station curvature covariance for the configured strain noise (from eq. 37's least
squares; the fit to curvatures is the fit to strains with ε₀ free per station) and P the prior
precision (σ = ``moment_prior_Nmm``, ``force_prior_N``): the regularisation that keeps a load
the strains barely see (the axial tip force of a straight backbone) bounded.

It is solved by Gauss–Newton on the joint system (a, θ): each step linearises the torque
balance, ``δa = −J_a⁻¹ (r + J_θ δθ)``, substitutes it into the measurement residual and solves
the regularised normal equations for δθ. So the statics and the fit converge together, without
a statics solve inside every fit iteration. Warm-started sample to sample (the previous a, θ);
the covariance of θ is the inverse normal matrix at the solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import ConvergenceError
from core.fbg.stations import StationEstimates
from core.loads import Loads, PointForce, PointMoment
from core.params import Manipulator
from core.rigid_link import Chain, ChainState
from core.so3 import Array
from core.statics import RigidLinkStatics

__all__ = ["ModelEstimates", "ModelReconstructor"]


@dataclass(frozen=True)
class ModelEstimates:
    """Per-sample results of the model fit. N samples; G + 1 output nodes."""

    s_mm: Array  # (G + 1,) arc lengths of ``points_mm``
    points_mm: Array  # (N, G + 1, 3)
    R_tip: Array  # (N, 3, 3)
    moments_body_Nmm: Array  # (N, n_seg, 3) fitted segment-end moments (body frame)
    tip_force_N: Array  # (N, 3) base frame
    tip_force_sigma_N: Array  # (N, 3) 1σ from the covariance (prior-bounded where unobserved)
    covariance: Array  # (N, p, p) of θ (units N·mm and N)
    chi2_per_dof: Array  # (N,) whitened misfit (≈ 1 when the noise model is right)
    iterations: Array  # (N,) Gauss–Newton steps

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[:, -1], dtype=float)


class ModelReconstructor:
    """Fits the rigid-link model's loads to station curvatures; keeps the last solution as the
    warm start of the next sample (a 1 kHz stream converges in one or two steps)."""

    def __init__(
        self,
        manip: Manipulator,
        links_per_segment: int | None = None,
        planar: bool | None = None,
        tolerance_rad: float = 1e-6,
        max_iterations: int = 30,
        refresh_every: int = 200,
        jacobian_reuse_rad: float = 1e-3,
        polish: bool = False,
        fallback: bool = True,
    ) -> None:
        sensing = manip.sensing
        lps = links_per_segment or sensing.model_links_per_segment
        self.planar = sensing.model_planar if planar is None else planar
        self.chain = Chain.from_manipulator(manip, lps * len(manip.segments))
        ends = manip.segment_ends_mm
        L = manip.length_mm
        layout = Loads(
            tuple(PointMoment(s, (0.0, 0.0, 0.0)) for s in ends),
            (PointForce(L, (0.0, 0.0, 0.0)),),
        )
        self.statics = RigidLinkStatics(self.chain, layout, tolerance_rad, max_iterations)
        self.tolerance_rad = tolerance_rad
        self.max_iterations = max_iterations
        self.refresh_every = refresh_every
        self.jacobian_reuse_rad = jacobian_reuse_rad
        self.polish = polish
        self.fallback = fallback  # a real-time caller may prefer the error to a slow fit
        self.polish_rad = 1e-5
        n_seg = len(ends)
        K = n_seg + 1
        m_axes = (1,) if self.planar else (0, 1)
        f_axes = (0, 2) if self.planar else (0, 1, 2)
        cols = [6 * k + ax for k in range(n_seg) for ax in m_axes]
        cols += [6 * n_seg + 3 + ax for ax in f_axes]
        self.n_params = len(cols)
        self._E = np.zeros((6 * K, self.n_params))  # θ → [M_ℓ, F_ℓ] per load
        self._E[cols, np.arange(self.n_params)] = 1.0
        self._n_moment_params = len(m_axes) * n_seg
        self._f_axes = f_axes
        prior = [sensing.moment_prior_Nmm] * self._n_moment_params + [sensing.force_prior_N] * len(
            f_axes
        )
        self._P = np.diag(1.0 / np.square(prior))
        self.stations_mm = np.asarray(manip.fbg.stations_mm, dtype=float)
        self._H = self.chain.curvature_weights(self.stations_mm)  # (S, n_joints)
        S, nj = self._H.shape
        # (2S × 2 n_joints): station k's (κ_x, κ_y) from the flattened joint rotations
        self._H2 = np.einsum("kj,ab->kajb", self._H, np.eye(2)).reshape(2 * S, 2 * nj)
        self._s_out = np.linspace(0.0, L, 2 * self.chain.n_links + 1)
        self._link_of_out, self._t_out = _locate(self._s_out, self.chain.link_length_mm)
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (next sample starts straight and unloaded)."""
        self._a = np.zeros((self.chain.n_joints, 2))
        self._theta = np.zeros(self.n_params)
        self._Jinv: Array | None = None  # inverse ∂r/∂a and ∂r/∂θ, reused as chord steps
        self._Jt: Array | None = None
        self._a_J = self._a.copy()  # joints where they were evaluated
        self._state: ChainState | None = None  # kinematics of the last evaluation
        self._zero_r = np.zeros(2 * self.chain.n_joints)
        self._age = 0

    def _set_theta(self, theta: Array) -> None:
        x = (self._E @ theta).reshape(-1, 6)
        self.statics.set_load_arrays(x[:, :3], x[:, 3:])

    def fit_one(
        self, kappa_body_per_mm: Array, valid: Array, whitening: Array
    ) -> tuple[ChainState, Array, Array, float, int]:
        """One sample: (S, 2) curvatures, (S,) validity, (2, 2) whitening L (Lᵀ L = Σ_κ⁻¹).
        Returns the chain state, θ, its covariance, χ²/dof and the step count."""
        rows = np.repeat(np.asarray(valid, dtype=bool), 2)
        Hv = self._H2[rows]
        y = np.asarray(kappa_body_per_mm, dtype=float).reshape(-1)[rows]
        Lw = np.asarray(np.kron(np.eye(int(rows.sum()) // 2), whitening), dtype=float)
        try:
            state, theta, N, it = self._gauss_newton(y, Hv, Lw)
        except ConvergenceError:
            if not self.fallback:
                raise
            # Far from the last solution, or so strongly nonlinear (a backbone curled past
            # 90°) that the joint Gauss–Newton steps cycle: a trust-region fit over θ with a
            # full statics solve per evaluation (slow, robust).
            state, theta, N, it = self._trust_region(y, Hv, Lw)
        a = self._a
        resid = Lw @ (y - Hv @ a.ravel())
        dof = max(1, resid.size - self.n_params)
        cov = np.asarray(np.linalg.inv(N), dtype=float)
        return state, theta, cov, float(resid @ resid / dof), it

    def _trust_region(self, y: Array, Hv: Array, Lw: Array) -> tuple[ChainState, Array, Array, int]:
        """Fallback: scipy's trust-region least squares on θ, each residual an equilibrium
        solve (warm-started), its Jacobian −Lw Hv J_a⁻¹ J_θ analytic."""
        from scipy.optimize import least_squares

        from core.errors import SolverError

        self.reset()
        sqrt_p = np.sqrt(np.diag(self._P))
        big = np.full(y.size + self.n_params, 1e6)
        cache: dict[bytes, ChainState] = {}

        def solve(theta: Array) -> ChainState | None:
            key = theta.tobytes()
            if key not in cache:
                self._set_theta(theta)
                try:
                    cache[key] = self.statics.solve(a0=self._a).state
                except SolverError:
                    return None
                self._a = cache[key].a
            return cache[key]

        def fun(theta: Array) -> Array:
            st = solve(theta)
            if st is None:
                return big
            return np.concatenate([Lw @ (y - Hv @ st.a.ravel()), sqrt_p * theta])

        def jac(theta: Array) -> Array:
            st = solve(theta)
            if st is None:
                return np.vstack([np.zeros((y.size, self.n_params)), np.diag(sqrt_p)])
            self._set_theta(theta)
            ev = self.statics.evaluate(st.a)
            Sa = -np.linalg.solve(
                self.statics.jacobian_at(ev), self.statics.load_jacobian(ev) @ self._E
            )
            return np.vstack([-(Lw @ (Hv @ Sa)), np.diag(sqrt_p)])

        res = least_squares(fun, np.zeros(self.n_params), jac=jac, method="trf", xtol=1e-12)
        state = solve(res.x)
        if not res.success or state is None:
            self.reset()
            raise ConvergenceError("model-based FBG fit (trust region)", int(res.nfev), res.cost)
        J = jac(res.x)
        self._a, self._theta, self._state = state.a.copy(), res.x.copy(), state
        self._Jinv = None
        return state, res.x.copy(), J.T @ J, int(res.nfev)

    def _gauss_newton(self, y: Array, Hv: Array, Lw: Array) -> tuple[ChainState, Array, Array, int]:
        """Gauss–Newton on (a, θ) from the stored warm start; stores the solution."""
        a, theta = self._a.copy(), self._theta.copy()
        P = self._P
        previous = np.inf
        state = self._state
        for it in range(1, self.max_iterations + 1):
            fresh = (
                self._Jinv is None
                or self._Jt is None
                or float(np.max(np.abs(a - self._a_J))) > self.jacobian_reuse_rad
            )
            if it == 1 and state is not None and not fresh:
                # Warm start from the last sample's converged joints: its torque balance holds
                # to well under the tolerance, so the first step needs no evaluation.
                r = self._zero_r
            else:
                self._set_theta(theta)
                ev = self.statics.evaluate(a)
                r, state = ev.r, ev.state
                if fresh:
                    self._Jinv = np.asarray(np.linalg.inv(self.statics.jacobian_at(ev)), float)
                    self._Jt = self.statics.load_jacobian(ev) @ self._E
                    self._a_J = a.copy()
                    self._age = 0
            assert self._Jinv is not None and self._Jt is not None
            X = self._Jinv @ np.column_stack([r, self._Jt])
            da0, Sa = -X[:, 0], -X[:, 1:]
            zw = Lw @ (y - Hv @ (a.ravel() + da0))
            Sw = Lw @ (Hv @ Sa)
            N = Sw.T @ Sw + P
            dtheta = np.linalg.solve(N, Sw.T @ zw - P @ theta)
            da = (da0 + Sa @ dtheta).reshape(-1, 2)
            biggest = float(np.max(np.abs(da)))
            if biggest > 0.2:  # far from the solution (cold start, big jump): damp the step
                da *= 0.2 / biggest
                dtheta *= 0.2 / biggest
            a = a + da
            theta = theta + dtheta
            if biggest < self.tolerance_rad and it > 1:
                if not self.polish or float(np.max(np.abs(a - self._a_J))) < self.polish_rad:
                    break
                self._Jinv = None  # converged on old Jacobians: one more step on fresh ones
            if biggest > 0.25 * previous and self._age > 0:
                self._Jinv = None  # chord steps contract too slowly: fresh Jacobians next step
            previous = biggest
        else:
            self.reset()
            raise ConvergenceError("model-based FBG fit", self.max_iterations, biggest)
        self._age += 1
        if self._age >= self.refresh_every:
            self._Jinv = None
        self._a, self._theta, self._state = a, theta, state
        # The last evaluation is within one (sub-tolerance) step of the solution: report its
        # kinematics rather than paying for another evaluation.
        return state, theta, N, it

    def fit(self, stations: StationEstimates) -> ModelEstimates:
        """Every sample of ``stations`` in order, each warm-started from the one before."""
        cov_k = stations.covariance[:2, :2]
        whitening = np.linalg.inv(np.linalg.cholesky(cov_k))
        N = stations.count
        G1 = self._s_out.shape[0]
        n_seg = self._n_moment_params // (1 if self.planar else 2)
        points = np.empty((N, G1, 3))
        R_tip = np.empty((N, 3, 3))
        moments = np.zeros((N, n_seg, 3))
        force = np.zeros((N, 3))
        sigma = np.zeros((N, 3))
        covs = np.empty((N, self.n_params, self.n_params))
        chi2 = np.empty(N)
        iters = np.empty(N, dtype=int)
        nm = self._n_moment_params
        for i in range(N):
            st, theta, cov, c2, it = self.fit_one(
                stations.kappa_body_per_mm[i], stations.valid[i], whitening
            )
            Q = st.Q[self._link_of_out]
            points[i] = st.p[self._link_of_out] + self._t_out[:, None] * Q[:, :, 2]
            R_tip[i] = st.Q[-1]
            if self.planar:
                moments[i, :, 1] = theta[:nm]
            else:
                moments[i, :, :2] = theta[:nm].reshape(n_seg, 2)
            force[i, list(self._f_axes)] = theta[nm:]
            sigma[i, list(self._f_axes)] = np.sqrt(np.diag(cov)[nm:])
            covs[i], chi2[i], iters[i] = cov, c2, it
        return ModelEstimates(self._s_out, points, R_tip, moments, force, sigma, covs, chi2, iters)


def _locate(s: Array, link_mm: float) -> tuple[Array, Array]:
    """Link index and offset along it for arc lengths ``s`` (the tip: last link's end)."""
    n_links = round(float(s[-1]) / link_mm)
    k = np.clip(np.floor(s / link_mm + 1e-9).astype(int), 0, n_links - 1)
    return k, s - k * link_mm
