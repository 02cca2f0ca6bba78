"""PNG figures for the CLI (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from core.errors import TendrilError
from core.validation import Fig9Result


def _pyplot() -> Any:
    """matplotlib's pyplot, headless; a clear error when the ``plots`` extra is missing."""
    try:
        import matplotlib
    except ImportError:
        raise TendrilError(
            "--plot needs matplotlib, the optional 'plots' extra (pip install 'tendril[plots]')"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig9b(res: Fig9Result, path: Path) -> None:
    """Fig. 9b: mean ± std (and max) tip error versus number of links, log–log."""
    plt = _pyplot()
    import numpy as np

    err = res.tip_error_mm
    n = np.array(res.links)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    mean, std = err.mean(axis=1), err.std(axis=1)
    ax.fill_between(n, np.maximum(mean - std, 1e-6), mean + std, alpha=0.25, label="mean ± std")
    ax.plot(n, mean, "o-", ms=3, label="mean")
    ax.plot(n, err.max(axis=1), "k--", lw=1, label="max")
    ref = mean[-1] * (n[-1] / n) ** 2
    ax.plot(n, ref, ":", color="gray", label="∝ 1/n²")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ticks = [t for t in (2, 5, 10, 20, 50, 100) if n.min() <= t <= n.max()]
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(t) for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("number of rigid links n")
    ax.set_ylabel("tip difference to Cosserat rod (mm)")
    ax.set_title(f"Rigid-link vs Cosserat, {len(res.cases)} loadings (Fig. 9b)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


_MODE_STYLE = {
    "ol": ("tab:red", "open loop"),
    "cl": ("tab:green", "closed loop"),
    "cl-noa": ("black", "closed loop, no avoidance"),
}


def plot_tracking(
    runs: dict[str, object], scenario: object, epsilon_mm: float, folder: Path
) -> list[Path]:
    """Figs. 12/13: (a) x–z trajectory, obstacles and final shapes; (b) error x; (c) error z;
    (d) obstacle distance with the ε band and collision shading; (e) bend angles."""
    plt = _pyplot()
    import numpy as np
    from matplotlib.patches import Circle

    folder.mkdir(parents=True, exist_ok=True)
    name = scenario.name  # type: ignore[attr-defined]
    fig, axes = plt.subplot_mosaic([["a", "b"], ["a", "c"], ["d", "e"]], figsize=(11, 10), dpi=110)
    ax = axes["a"]
    P = scenario.path.points_mm  # type: ignore[attr-defined]
    ax.plot(P[:, 0], P[:, 2], "k--", lw=1, label="reference")
    for ob in scenario.obstacles:  # type: ignore[attr-defined]
        for t, alpha in ((0.0, 0.25), (scenario.duration_s, 0.6)):  # type: ignore[attr-defined]
            c = ob.center_at(t)
            ax.add_patch(
                Circle((c[0], c[2]), ob.radius_mm, fill=False, color="tab:blue", alpha=alpha)
            )
    for mode, run in runs.items():
        color, label = _MODE_STYLE[mode]
        a = run.arrays()  # type: ignore[attr-defined]
        ax.plot(
            a["measured_tip_mm"][:, 0], a["measured_tip_mm"][:, 2], color=color, lw=1, label=label
        )
        last = run.shapes[max(run.shapes)]  # type: ignore[attr-defined]
        ax.plot(last[:, 0], last[:, 2], color=color, lw=2, alpha=0.7)
        t = a["t_s"]
        e = a["reference_mm"] - a["measured_tip_mm"]
        axes["b"].plot(t, e[:, 0], color=color, lw=1, label=label)
        axes["c"].plot(t, e[:, 2], color=color, lw=1)
        axes["d"].plot(t, a["obstacle_distance_mm"], color=color, lw=1)
        axes["e"].plot(t, np.degrees(a["q"][:, 1]), color=color, lw=1)
        axes["e"].plot(t, np.degrees(a["q"][:, 2]), color=color, lw=1, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_title(f"{name}: tip paths and final shapes")
    ax.legend(loc="lower left", fontsize=8)
    axes["b"].set_ylabel("error x (mm)")
    axes["b"].legend(fontsize=8)
    axes["c"].set_ylabel("error z (mm)")
    d = axes["d"]
    d.axhline(epsilon_mm, color="gray", ls="--", lw=1, label="ε")
    lo = min(-1.0, d.get_ylim()[0])
    d.axhspan(lo, 0.0, color="gray", alpha=0.3, label="collision")
    d.set_ylim(bottom=lo)
    d.set_ylabel("‖d₀‖ obstacle distance (mm)")
    d.legend(fontsize=8)
    axes["e"].set_ylabel("bend angle (°): q2 solid, q3 dashed")
    for k in "bcde":
        axes[k].set_xlabel("t (s)")
        axes[k].grid(alpha=0.3)
    fig.tight_layout()
    path = folder / f"{name}.png"
    fig.savefig(path)
    plt.close(fig)
    return [path]


def plot_validation(run: object, folder: Path) -> list[Path]:
    """Fig. 10: tip deflection in x, model vs FBG-measured, and shapes at the extremes."""
    plt = _pyplot()
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    a = run.arrays()  # type: ignore[attr-defined]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=110)
    ax1.plot(a["t_s"], a["model_tip_mm"][:, 0], "k--", label="model")
    ax1.plot(a["t_s"], a["measured_tip_mm"][:, 0], "tab:green", label="FBG (measured)")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel("tip deflection x (mm)")
    ax1.legend()
    ax1.grid(alpha=0.3)
    shapes = run.shapes  # type: ignore[attr-defined]
    models = run.model_shapes  # type: ignore[attr-defined]
    times = sorted(shapes)
    x_tip = {t: shapes[t][-1, 0] for t in times}
    for t in (max(times, key=lambda k: x_tip[k]), min(times, key=lambda k: x_tip[k])):
        ax2.plot(shapes[t][:, 0], shapes[t][:, 2], "tab:green")
        ax2.plot(models[t][:, 0], models[t][:, 2], "k--")
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("z (mm)")
    ax2.set_title("shapes at the extremes: FBG (green) and model (dashed)")
    err = np.linalg.norm((a["model_tip_mm"] - a["measured_tip_mm"])[:, [0, 2]], axis=1)
    fig.suptitle(f"{run.scenario}: open-loop tip error max {err.max():.2f} mm")  # type: ignore[attr-defined]
    fig.tight_layout()
    path = folder / f"{run.scenario}.png"  # type: ignore[attr-defined]
    fig.savefig(path)
    plt.close(fig)
    return [path]


def plot_force(runs: dict[str, Any], name: str, folder: Path) -> list[Path]:
    """Fig. 14-style panels per mode: the simulated force sensor's truth against the tip-force
    estimate with its ±2σ band, axial (pushing on the tip) and lateral; the paper's tared
    E·A·ε₀ (uncorrected, 0.2 s moving average) beside the axial for comparison."""
    plt = _pyplot()

    paths = []
    for mode, run in runs.items():
        a = run.force.arrays()
        if a["t_s"].size == 0:
            continue
        t = a["t_s"]
        fig, axes = plt.subplots(2, 1, figsize=(7.2, 5.6), dpi=120, sharex=True)
        for ax, key, label in (
            (axes[0], "axial", "axial (pushing on the tip)"),
            (axes[1], "lateral", "lateral (in-plane normal, +x side)"),
        ):
            est, sig = a[f"{key}_N"], a[f"{key}_sigma_N"]
            ax.fill_between(
                t,
                est - 2 * sig,
                est + 2 * sig,
                color="tab:blue",
                alpha=0.25,
                lw=0,
                label="estimate ± 2σ",
            )
            ax.plot(t, est, color="tab:blue", lw=1, label="estimate (Kalman-filtered)")
            ax.plot(t, a[f"true_{key}_N"], "k--", lw=1.2, label="force sensor (simulated truth)")
            if key == "axial":
                ax.plot(
                    t,
                    run.force.uncompensated_axial_N(),
                    color="tab:orange",
                    lw=0.8,
                    alpha=0.8,
                    label="E·A·ε₀, tared (the paper's, uncorrected)",
                )
            contact = a["in_contact"] > 0.5
            if contact.any():
                ax.fill_between(
                    t,
                    0,
                    1,
                    where=contact,
                    transform=ax.get_xaxis_transform(),
                    color="tab:red",
                    alpha=0.08,
                    lw=0,
                    label="contact alarm",
                )
            ax.set_ylabel(f"{label} (N)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="upper left")
        axes[1].set_xlabel("time (s)")
        axes[0].set_title(f"{name}, {mode}: tip force, estimate vs truth (cf. Fig. 14)")
        fig.tight_layout()
        path = folder / f"{name}-{mode}-force.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths
