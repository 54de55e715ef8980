"""Preview PNGs of a simulated sky (``ksztri simulate --preview``): coadd maps and spectra."""

from __future__ import annotations

import numpy as np

from ..outputs import pyplot, save_figure

__all__ = ["write_preview"]


def write_preview(sim, out_dir, coadds, measured, truth) -> None:
    """``preview_maps.png`` (coadd of every channel, μK) and ``preview_spectra.png``
    (components' D_ℓ in μK², this sky's against the input; ``docs/simulator.md``)."""
    plt = pyplot()

    n = len(coadds)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.4), squeeze=False)
    for ax, (name, m) in zip(axes[0], coadds.items(), strict=True):
        v = np.percentile(np.abs(m), 99)
        im = ax.imshow(m, origin="lower", cmap="RdBu_r", vmin=-v, vmax=v)
        ax.set_title(f"{name} coadd (μK)")
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    save_figure(fig, out_dir / "preview_maps.png", dpi=90)
    fig, ax = plt.subplots(figsize=(7, 5))
    lc = np.asarray(measured["ell_centers"])
    fac = lc * (lc + 1) / (2 * np.pi)
    ell = np.asarray(truth["injected_spectra"]["ell"], float)
    ref = sim.instrument.channels[0].name
    for ch in sim.instrument.channels:
        if abs(ch.freq_ghz - 150) < abs(sim.instrument.channel(ref).freq_ghz - 150):
            ref = ch.name
    inj = truth["injected_spectra"]["channels"][ref]
    meas = {**measured["bb"], **measured["channels"][ref]}
    for i, (k, v) in enumerate(meas.items()):
        col = f"C{i % 10}"
        ax.plot(lc, fac * np.asarray(v), "o", ms=3, color=col, label=f"{k} (sim)")
        if k in inj:
            ax.plot(ell, ell * (ell + 1) / (2 * np.pi) * np.asarray(inj[k]), "-", color=col,
                    lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(1e-2, 1e4)
    ax.set_xlabel("ℓ")
    ax.set_ylabel("D_ℓ [μK²]")
    ax.set_title(f"components at {ref}: points = this sky, lines = input")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, out_dir / "preview_spectra.png", dpi=90)
