"""PNG figures for the CLI (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

from core.validation import Fig9Result


def plot_fig9b(res: Fig9Result, path: Path) -> None:
    """Fig. 9b: mean ± std (and max) tip error versus number of links, log–log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
