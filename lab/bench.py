"""Benchmarks: each prints a ratio against a named baseline measured in the same run.

Noisy shared machines: every figure is a median over many repeats.
"""

from __future__ import annotations

import gc
import time
from typing import Any

import numpy as np

from core.loads import Loads, PointForce, PointMoment
from core.params import testbed
from core.rigid_link import Chain
from core.statics import RigidLinkStatics

_OMEGA = 2 * np.pi * 0.1  # the paper's 0.1 Hz validation motion (§VI-B)


def _loads(t_s: float, length_mm: float, s1_mm: float) -> Loads:
    """3-D loading at time t: segment moments swinging at 0.1 Hz, a constant oblique tip force."""
    c, s = np.cos(_OMEGA * t_s), np.sin(_OMEGA * t_s)
    return Loads(
        (
            PointMoment(s1_mm, (40.0 * s, 150.0 * c, 0.0)),
            PointMoment(length_mm, (-25.0 * s, -125.0 * c, 0.0)),
        ),
        (PointForce(length_mm, (0.1, 0.05, -0.1)),),
    )


def bench_statics(repeats: int = 200, rate_hz: float = 1000.0, links: int = 20) -> dict[str, Any]:
    """Rigid-link statics (analytic Jacobian, Newton/chord) against scipy's ``fsolve`` with its
    finite-difference Jacobian on the same residual.

    * warm: each tick of a 1 kHz loop starts from the previous tick's solution;
    * cold: from the straight configuration;
    * fsolve (baseline): MINPACK hybrd from the same warm start, and from straight.
    """
    from scipy.optimize import fsolve

    if repeats < 10:
        raise ValueError(f"repeats must be >= 10, got {repeats}")
    manip = testbed()
    L, s1 = manip.length_mm, manip.segment_ends_mm[0]
    chain = Chain.from_manipulator(manip, links)
    times = [k / rate_hz for k in range(repeats + 1)]
    solver = RigidLinkStatics(chain, _loads(times[0], L, s1))
    prev = solver.solve().a
    warm_ms, solutions = [], [prev]
    for t in times[1:]:
        sol = solver.solve(_loads(t, L, s1), a0=prev)
        warm_ms.append(sol.solve_s * 1e3)
        prev = sol.a
        solutions.append(prev)

    n_base = max(10, repeats // 10)
    cold_ms = []
    for t in times[1 : n_base + 1]:
        cold = RigidLinkStatics(chain, _loads(t, L, s1))
        t0 = time.perf_counter()
        cold.solve()
        cold_ms.append((time.perf_counter() - t0) * 1e3)

    fs_warm, fs_cold, worst = [], [], 0.0
    base = RigidLinkStatics(chain, _loads(times[0], L, s1))
    for k, t in enumerate(times[1 : n_base + 1], start=1):
        base.set_loads(_loads(t, L, s1))
        t0 = time.perf_counter()
        x = fsolve(base.residual, solutions[k - 1].ravel(), xtol=1e-8)
        fs_warm.append((time.perf_counter() - t0) * 1e3)
        worst = max(worst, float(np.max(np.abs(x - solutions[k].ravel()))))
        t0 = time.perf_counter()
        fsolve(base.residual, np.zeros(2 * chain.n_joints), xtol=1e-8)
        fs_cold.append((time.perf_counter() - t0) * 1e3)

    warm = float(np.median(warm_ms))
    fsw = float(np.median(fs_warm))
    fsc = float(np.median(fs_cold))
    return {
        "links": links,
        "samples": repeats,
        "warm_ms": warm,
        "warm_p90_ms": float(np.percentile(warm_ms, 90)),
        "cold_ms": float(np.median(cold_ms)),
        "fsolve_ms": fsw,
        "fsolve_cold_ms": fsc,
        "ratio": fsw / warm,
        "ratio_cold_fsolve": fsc / warm,
        "max_solution_difference_rad": worst,
    }


def _fbg_stream(samples: int, rate_hz: float, noise_ue: float, seed: int) -> tuple[Any, Any]:
    """Strains of a manipulator moving as in :func:`bench_statics` (true shape: a 60-link
    chain, finer than the model method's), sampled at ``rate_hz`` with white noise."""
    from core.fbg import station_curvature_chain, synthetic_strains_ue

    manip = testbed()
    L, s1 = manip.length_mm, manip.segment_ends_mm[0]
    chain = Chain.from_manipulator(manip, 60)
    solver = RigidLinkStatics(chain, _loads(0.0, L, s1))
    a = None
    kappa = []
    for k in range(samples):
        a = solver.solve(_loads(k / rate_hz, L, s1), a0=a).a
        kappa.append(station_curvature_chain(chain, a, manip.fbg))
    rng = np.random.default_rng(seed)
    return manip, synthetic_strains_ue(manip.fbg, np.array(kappa), noise_ue=noise_ue, rng=rng)


def _model_baseline(manip: Any, strains: Any) -> float:
    """Samples/s of the textbook model fit: scipy ``least_squares`` (finite-difference
    Jacobian) on the loads, each residual a warm-started rigid-link statics solve."""
    from scipy.optimize import least_squares

    from core.fbg import ModelReconstructor, StationFit

    est = StationFit(manip.fbg).fit(strains)
    model = ModelReconstructor(manip)
    chain, statics = model.chain, model.statics
    H2, E, P = model._H2, model._E, model._P
    W = np.linalg.inv(np.linalg.cholesky(est.covariance[:2, :2]))
    Lw = np.kron(np.eye(len(manip.fbg.stations_mm)), W)
    prior = np.sqrt(np.diag(P))
    theta = np.zeros(model.n_params)
    a = np.zeros((chain.n_joints, 2))

    def residual(th: Any, y: Any) -> Any:
        nonlocal a
        x = (E @ th).reshape(-1, 6)
        statics.set_load_arrays(x[:, :3], x[:, 3:])
        sol = statics.solve(a0=a)
        a = sol.a
        return np.concatenate([Lw @ (y - H2 @ sol.a.ravel()), prior * th])

    t0 = time.perf_counter()
    for i in range(est.count):
        y = est.kappa_body_per_mm[i].ravel()
        theta = least_squares(residual, theta, args=(y,), xtol=1e-10).x
    return est.count / (time.perf_counter() - t0)


def _per_s(run: Any, items: int, repeats: int) -> float:
    """The median over ``repeats`` of ``items`` per second of ``run()``."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        rates.append(items / (time.perf_counter() - t0))
    return float(np.median(rates))


def _force_per_s(samples: int, repeats: int) -> float:
    """Samples/s of the actuation-aware tip-force estimate (core/force.py) alone, on a stream
    of the simulated testbed bending (tendon friction, FBG noise), the station fits and the
    reconstructed shapes computed beforehand (the loop's sense phase makes them anyway)."""
    from core.fbg import LoopSensor
    from core.force import TipForceEstimator
    from core.tendons import TendonModel
    from drivers.sim.testbed import SimTestbed

    manip = testbed()
    sim, sensor, tm = SimTestbed(manip, seed=2), LoopSensor(manip, planar=True), TendonModel(manip)
    rows = []
    for k in range(samples):
        t = k / 100.0
        bends = np.radians(25.0) * np.sin(2 * np.pi * 0.1 * t) * np.array([1.0, -1.0])
        shape = sim.apply(tm.for_bends(bends).pull_in_mm, 0.0)
        nodes = sensor.points_xz(sim.strains_ue())
        rows.append(
            (
                sensor.last_kappa_y.copy(),
                sensor.last_station_axial_ue.copy(),
                sensor.last_valid.copy(),
                nodes,
                shape.tension_motor_N.copy(),
                sim.u.copy(),
            )
        )
    s_nodes = sensor.s_nodes_mm

    def run() -> None:
        est = TipForceEstimator(manip)
        for kap, ax, ok, nodes, T, u in rows:
            est.update(kap, ax, ok, nodes, s_nodes, T, u)

    return _per_s(run, samples, repeats)


def bench_fbg(
    samples: int = 1000, batch: int = 20000, repeats: int = 3, noise_ue: float = 10.0
) -> dict[str, Any]:
    """FBG reconstruction throughput per method, on one core (the process is pinned to one
    CPU while it runs), medians over ``repeats``.

    * interp, paper: ``batch`` samples in one call (vectorised over samples);
    * model: a stream of ``samples`` at 1 kHz, each warm-started from the one before;
    * baselines: interp and paper called once per sample in a plain Python loop; model: scipy
      ``least_squares`` with a finite-difference Jacobian around a statics solve.
    """
    import os

    from core.fbg import Reconstructor

    if samples < 50 or batch < samples or repeats < 1:
        raise ValueError("need samples >= 50, batch >= samples, repeats >= 1")
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if affinity:
        os.sched_setaffinity(0, {min(affinity)})
    try:
        manip, stream = _fbg_stream(samples, 1000.0, noise_ue, seed=1)
        big = np.tile(stream, (batch // samples + 1, 1))[:batch]
        out: dict[str, Any] = {"samples": samples, "batch": batch, "noise_ue": noise_ue}
        base: dict[str, float] = {}
        for method in ("interp", "paper"):
            rec = Reconstructor(manip, method)
            rec.reconstruct(stream[:10])
            out[f"{method}_per_s"] = _per_s(lambda r=rec: r.reconstruct(big), batch, repeats)
            n_loop = min(samples, 500)

            def one_by_one(r: Any = rec, n: int = n_loop) -> None:
                for row in stream[:n]:
                    r.reconstruct(row)

            base[method] = _per_s(one_by_one, n_loop, repeats)
        rec = Reconstructor(manip, "model")
        rec.reconstruct(stream[:10])
        out["model_per_s"] = _per_s(lambda: rec.reconstruct(stream), samples, repeats)
        base["model"] = _model_baseline(manip, stream[:30])
        out["force_per_s"] = _force_per_s(samples, repeats)
        out["baseline_per_s"] = base
        out["ratio"] = {m: out[f"{m}_per_s"] / base[m] for m in ("interp", "paper", "model")}
        # the loop's tip-force estimate against today's model fit (its loads: a tip force)
        out["ratio"]["force_vs_model"] = out["force_per_s"] / out["model_per_s"]
        out["baseline_names"] = {
            "interp": "interp, one sample per call in a Python loop",
            "paper": "paper, one sample per call in a Python loop",
            "model": "scipy least_squares (FD Jacobian) around a warm rigid-link statics solve",
            "force_vs_model": "the loop's tip-force estimate against the model method's fit",
        }
        out["cpus"] = 1 if affinity else os.cpu_count()
        return out
    finally:
        if affinity:
            os.sched_setaffinity(0, affinity)


def _control_setup(links: int) -> tuple[Any, Any, Any, Any, Any]:
    """A mid-trajectory state of Case I: bent, an obstacle within ε, a noisy strain sample."""
    import dataclasses

    from core.controller import Controller
    from core.fbg import LoopSensor
    from core.scenario import load_scenario
    from drivers.sim import SimTestbed

    manip = testbed()
    manip = dataclasses.replace(manip, control=dataclasses.replace(manip.control, links=links))
    sc = load_scenario("case1", manip)
    manip = sc.manipulator(manip)
    from lab.experiment import plan_for

    assert sc.path is not None
    # the run's plan: its pull is evaluated every tick while the reference moves
    plan = plan_for(manip, sc, np.array([sc.insertion_mm, 0.0, 0.0]))
    ctl = Controller(manip, "cl", sc.obstacles, plan=plan)
    ctl.reset(np.array([10.0, -0.25, 0.05]))
    sim = SimTestbed(manip, seed=3)
    sim.apply(ctl.tendons.for_bends(ctl.q[1:]).pull_in_mm, 10.0)
    strains = np.array([sim.strains_ue() for _ in range(64)])
    global _CONTROL_SIM
    _CONTROL_SIM = sim  # the tensions and friction state behind the strains (bench_control)
    return manip, sc, ctl, LoopSensor(manip, planar=True), strains


_CONTROL_SIM: Any = None


def bench_control(ticks: int = 3000, links: int = 20) -> dict[str, Any]:
    """Per-tick time of sense (strains → shape, interp) + control (eq. 20 with the critical
    point) + tendon model (eqs. 26–36), on one core, against the same tick written with
    scipy's generic routines: SVD-based damped pseudo-inverse (``scipy.linalg.svd``), the
    general 3-D rigid-link Jacobian, and ``scipy.optimize.nnls`` for the tensions.

    Both run with the cyclic garbage collector paused, as the real-time loop runs (its pauses
    are scheduled between ticks, not inside them)."""
    import os

    from scipy.linalg import svd
    from scipy.optimize import nnls

    from core.obstacles import critical_point
    from core.rigid_link import reduced_jacobian, reduced_state

    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if affinity:
        os.sched_setaffinity(0, {min(affinity)})
    try:
        manip, sc, ctl, rec, strains = _control_setup(links)
        q0 = ctl.q.copy()
        ref, vel = sc.path.at(8.0)
        base_z = np.array([0.0, 0.0, q0[0]])
        times: list[float] = []
        # as the real-time loop runs: no cyclic-garbage collection pauses inside ticks
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.disable()
        # Interleaved, tick by tick, so that the machine's drift (it is shared) falls on all
        # alike: the tick alone; with the tip-force estimate (core/force.py) after the sense
        # every tick (the loop up to 100 Hz); and every 10th tick (the loop at 1 kHz).
        from core.force import TipForceEstimator

        # the drives' feedback behind the strains, and the friction state the loop's estimate
        # would have tracked there (the sim's)
        sim = _CONTROL_SIM
        ests = {}
        for every in (1, 10):
            ests[every] = TipForceEstimator(manip)
            ests[every].z, ests[every].u_last = sim.z.tolist(), sim.u.tolist()
        T_fb, u_fb = sim.shape.tension_motor_N.copy(), sim.u.copy()
        with_force: dict[int, list[float]] = {1: [], 10: []}
        force_ms: list[float] = []
        seen = {1: 0, 10: 0}
        for k in range(3 * (ticks + 50)):
            variant = (0, 1, 10)[k % 3]
            ctl.reset(q0)
            t0 = time.perf_counter()
            meas = rec.points_xz(strains[k % len(strains)], q0[0])
            ctl.step_xz(8.0, ref, vel, meas, rec.s_nodes_mm)
            t1 = time.perf_counter()
            # as the loop does it: after the set-points went out (off the read → write path)
            if variant and seen[variant] % variant == 0:
                ests[variant].update(
                    rec.last_kappa_y,
                    rec.last_station_axial_ue,
                    rec.last_valid,
                    meas,
                    rec.s_nodes_mm,
                    T_fb,
                    u_fb,
                )
                if variant == 1 and k >= 150:
                    force_ms.append((time.perf_counter() - t1) * 1e3)
            t2 = time.perf_counter()
            if k >= 150:
                if variant:
                    with_force[variant].append((t2 - t0) * 1e3)
                else:
                    times.append((t1 - t0) * 1e3)
            if variant:
                seen[variant] += 1
        if gc_was_enabled:
            gc.enable()
        from core.fbg import Reconstructor

        full = Reconstructor(manip, "interp")
        chain = ctl.model.chain
        tm = ctl.tendons
        ctlset = manip.control

        def dls_svd(J: Any) -> Any:
            U, s, Vt = svd(J, full_matrices=False)
            smin = s.min()
            lam2 = 0.0
            if smin < ctlset.singular_threshold:
                lam2 = ctlset.damping_max**2 * (1 - (smin / ctlset.singular_threshold) ** 2)
            return Vt.T @ np.diag(s / (s**2 + lam2)) @ U.T

        base = []
        gc.collect()
        gc.disable()  # the baseline gets the same conditions
        for k in range(max(200, ticks // 5) + 20):
            t0 = time.perf_counter()
            meas = full.reconstruct(strains[k % len(strains)]).points_mm[0] + base_z
            st = reduced_state(chain, q0, planar=True)
            J = reduced_jacobian(st, chain, chain.length_mm, planar=True)[[3, 5]]
            Jinv = dls_svd(J)
            e = (ref - meas[-1])[[0, 2]]
            qd = Jinv @ (vel[[0, 2]] + ctl.gain * e)
            cp = critical_point(meas, sc.obstacles, 8.0)
            if cp is not None and cp.distance_mm <= ctlset.avoidance_distance_mm:
                Jc = reduced_jacobian(st, chain, cp.s_mm, planar=True)[[3, 5]]
                n = cp.d0_mm / max(abs(cp.distance_mm), 1e-9)
                xc = ctlset.avoidance_speed_mm_per_s * (1 - cp.distance_mm / 5.0) * n[[0, 2]]
                qd = qd + (np.eye(3) - Jinv @ J) @ (dls_svd(Jc) @ xc)
            q = q0 + qd / ctlset.rate_hz
            M = tm.segment_end_moments(tm.internal_moments_for_bends(q[1:]))
            T = np.full(tm.arm.shape[0], tm.pretension_N)
            for seg in range(tm.n_seg):
                idx = np.flatnonzero(tm.seg_of_tendon == seg)
                A = tm.arm[idx].T
                T[idx] += nnls(A, M[seg] - A @ T[idx])[0]
            tm.pull_in_mm(T)
            if k >= 20:
                base.append((time.perf_counter() - t0) * 1e3)
        if gc_was_enabled:
            gc.enable()
        p50 = float(np.percentile(times, 50))
        b50 = float(np.percentile(base, 50))
        return {
            "links": links,
            "ticks": ticks,
            "tick_p50_ms": p50,
            "tick_p99_ms": float(np.percentile(times, 99)),
            "baseline_p50_ms": b50,
            "baseline_p99_ms": float(np.percentile(base, 99)),
            "ratio": b50 / p50,
            # the tip-force estimate alone, and the tick's busy time with it (every tick: the
            # loop up to 100 Hz; every 10th: at 1 kHz); the read → write path is the tick's
            "force_p50_ms": float(np.percentile(force_ms, 50)),
            "force_p99_ms": float(np.percentile(force_ms, 99)),
            "busy_with_force_p99_ms": float(np.percentile(with_force[1], 99)),
            "busy_force_every_10th_p99_ms": float(np.percentile(with_force[10], 99)),
            "baseline_name": "full 3-D FBG reconstruction (2 mm), scipy svd DLS, general 3-D "
            "Jacobian, scipy nnls tensions",
        }
    finally:
        if affinity:
            os.sched_setaffinity(0, affinity)
