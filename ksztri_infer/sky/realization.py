"""What one in-memory draw of the simulator holds: :class:`SkyFields` and :class:`SkyRealization`.

Both are frozen dataclasses (their fields cannot be rebound; the arrays of a realisation's
maps are read-only, because a shared-split channel holds one array in every split).
Harmonic arrays live on the real-FFT half plane of the geometry (shape (ny, nx//2+1)) in
μK_CMB·sr; real maps are (ny, nx) in μK_CMB. See ``docs/simulator.md`` ("In-memory draws").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..flatsky import FlatSkyGeometry

__all__ = ["COMPONENTS", "SkyFields", "SkyRealization"]

#: names accepted by ``SkySimulator.draw(components=...)``: the sky components of the
#: config, the injected sources of ``components.point_sources``, and the instrument noise
COMPONENTS = ("cmb", "patchy_ksz", "late_ksz", "tsz", "cib_clustered", "radio", "dusty",
              "point_sources", "noise")


@dataclass(frozen=True)
class SkyFields:
    """Frequency-independent fields and catalogues of one sky (harmonic, unbeamed).

    ``bb``: the blackbody sum CMB + patchy kSZ + late kSZ (μK·sr); ``y``: Compton y·sr
    (``None`` without tSZ); ``cib``: clustered CIB at its reference frequency (μK·sr);
    ``radio``, ``dusty``: :class:`~ksztri_infer.sky.sources.SourceCatalog`; ``clusters``:
    :class:`~ksztri_infer.sky.tsz.ClusterCatalog`; ``tau``: the harmonic τ field that
    modulates the patchy kSZ; ``parts``: the blackbody components one by one (``cmb``,
    ``patchy_ksz``, ``late_ksz``) when they were kept; ``info``: numbers drawn
    (``n_clusters``, ``n_radio``, ``n_dusty``, ``patchy_ksz_clipped_fraction``).
    """

    bb: np.ndarray
    y: np.ndarray | None = None
    cib: np.ndarray | None = None
    radio: object | None = None
    dusty: object | None = None
    clusters: object | None = None
    tau: np.ndarray | None = None
    parts: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """The dict form of ``SkySimulator.draw_common`` (keys only for what was drawn)."""
        out = {"bb": self.bb, "parts": self.parts, "info": self.info}
        for key in ("y", "cib", "radio", "dusty", "clusters", "tau"):
            v = getattr(self, key)
            if v is not None:
                out[key] = v
        return out

    @classmethod
    def from_dict(cls, d: dict) -> SkyFields:
        return cls(bb=d["bb"], y=d.get("y"), cib=d.get("cib"), radio=d.get("radio"),
                   dusty=d.get("dusty"), clusters=d.get("clusters"), tau=d.get("tau"),
                   parts=d.get("parts", {}), info=d.get("info", {}))


@dataclass(frozen=True)
class SkyRealization:
    """One simulated sky in memory: exactly the numbers ``ksztri simulate`` writes.

    ``maps[channel][k]`` is split ``k`` of ``channel``: beam-convolved sky plus that split's
    noise, (ny, nx) float64 in μK_CMB, Fourier-masked when ``fourier_mask_applied``
    (``output.apply_fourier_mask``). The arrays are read-only; a shared-split (Planck)
    channel holds the same array in every split. ``components`` are the components drawn;
    ``fields`` the frequency-independent fields, catalogues and τ; ``channel_components``
    (with ``keep_components``) the unbeamed harmonic map of every component at every
    channel (``tsz``, ``cib_clustered``, ``radio``, ``dusty`` and the blackbody ``cmb``,
    ``patchy_ksz``, ``late_ksz``, the same at every channel); ``hits`` the relative
    hit-count map that modulates the noise (``None`` for homogeneous noise).
    ``geometry`` is the geometry of the written maps (``SkySimulator.written_geometry``:
    with their CAR WCS, the pixel size through the FITS round trip), so processing a draw
    in memory gives exactly what processing the files of ``ksztri simulate`` gives.
    """

    seed: int
    geometry: FlatSkyGeometry
    lmax: int
    n_splits: int
    channels: tuple
    components: frozenset
    maps: dict
    fields: SkyFields
    channel_components: dict = field(default_factory=dict)
    hits: np.ndarray | None = None
    fourier_mask_applied: bool = False

    @property
    def channel_names(self) -> list:
        return [c.name for c in self.channels]

    @property
    def tau(self) -> np.ndarray | None:
        """Harmonic τ field (``None`` without patchy kSZ)."""
        return self.fields.tau

    def tau_map(self) -> np.ndarray | None:
        """τ in real space (what ``tau.fits`` holds, before the dtype cast, to round-off)."""
        return None if self.fields.tau is None else self.geometry.harm2map(self.fields.tau)

    @property
    def catalog(self) -> dict:
        """``{"radio": SourceCatalog, "dusty": SourceCatalog, "clusters": ClusterCatalog}``
        for the populations drawn (all sources, not only those above the catalogue cuts)."""
        f = self.fields
        return {k: v for k, v in (("radio", f.radio), ("dusty", f.dusty),
                                  ("clusters", f.clusters)) if v is not None}

    def harm(self, channel: str, split: int) -> np.ndarray:
        """Harmonic transform of ``maps[channel][split]`` (one forward FFT)."""
        return self.geometry.map2harm(self.maps[channel][split])

    def coadd(self, channel: str) -> np.ndarray:
        """Split average of ``channel`` (for a shared-split channel: its one map)."""
        ms = self.maps[channel]
        if all(m is ms[0] for m in ms):
            return np.array(ms[0])
        return sum(ms[1:], np.array(ms[0])) / len(ms)
