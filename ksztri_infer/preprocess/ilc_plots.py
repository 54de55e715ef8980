"""Figures of a ``ksztri ilc`` run: the weights per variant and the per-split noise
(``docs/preprocess.md``, "Harmonic ILC")."""

from __future__ import annotations

import numpy as np

from ..outputs import pyplot, save_figure

__all__ = ["ilc_plots"]


def ilc_plots(tmp, ilc, weights, spectra, channels):
    """``ilc_weights.png`` and ``ilc_noise.png`` in ``tmp``; returns their names."""
    plt = pyplot()
    ell = ilc.ell
    fig, axes = plt.subplots(1, len(weights), figsize=(4.2 * len(weights), 3.4), squeeze=False)
    for ax, (v, w) in zip(axes[0], weights.items()):
        for i, c in enumerate(channels):
            ax.plot(ell[100:], w[i, 100:], label=c.name, lw=1)
        ax.set_title(v)
        ax.set_xlabel(r"$\ell$")
        ax.axhline(0, color="k", lw=0.5)
    axes[0][0].set_ylabel("ILC weight")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, tmp / "ilc_weights.png", dpi=110)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    d = ell * (ell + 1) / (2 * np.pi)
    for i, c in enumerate(channels):
        n = spectra["noise_split"][i, i]
        if c.shared_splits or not np.any(n[100:] > 1e-6 * np.abs(spectra["cov_split"][i, i][100:]).max()):
            continue  # one map in every split: its noise is not split noise
        ax.semilogy(ell[100:], np.clip(d * n, 1e-3, None)[100:], lw=1, label=f"{c.name} (split)")
    for v in weights:
        ax.semilogy(ell[100:], np.clip(d * spectra[f"noise_split_{v}"], 1e-3, None)[100:], lw=2,
                    label=f"ILC {v}")
    ax.set_xlabel(r"$\ell$")
    ax.set_ylabel(r"$D_\ell^{\rm noise}$ per split [$\mu$K$^2$], beam-deconvolved")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, tmp / "ilc_noise.png", dpi=110)
    return ["ilc_weights.png", "ilc_noise.png"]
