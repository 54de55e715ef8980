"""The multi-frequency sky simulator behind ``ksztri simulate``: the public entry points.

The simulator is split along its seams:

* :mod:`.schema` — the config schema, the shipped default and the cross-key checks
  (:func:`load_config`);
* :mod:`.draw` — :class:`SkySimulator`: models built once from a config, and
  :meth:`SkySimulator.draw` returning one sky in memory (:class:`SkyRealization`, no
  file written), with components switched on or off and any subset of channels;
* :mod:`.writer` — :meth:`SkySimulator.run` / :func:`simulate`: draw one sky and write
  its FITS maps, mask, τ, catalogue and truth files atomically;
* :mod:`.preview` — the preview PNGs.

See ``docs/simulator.md`` for the sky model, the components and the presets.
"""

from __future__ import annotations

from .draw import SkySimulator
from .realization import COMPONENTS, SkyFields, SkyRealization
from .schema import SCHEMA, default_config_path, load_config

__all__ = ["SCHEMA", "default_config_path", "load_config", "SkySimulator", "SkyRealization",
           "SkyFields", "COMPONENTS", "simulate"]


def simulate(config=None, out_dir=None, seed=None, preview=False, progress=False) -> dict:
    """Validate ``config`` (path, dict or None = shipped default) and run one simulation."""
    if out_dir is None:
        raise ValueError("out_dir must be given")
    return SkySimulator(load_config(config)).run(out_dir, seed=seed, preview=preview,
                                                 progress=progress)
