"""cobaya adapter: the same C_L^KK log-likelihood as a ``cobaya.likelihood.Likelihood``.

(docs/inference.md, "cobaya".) Needs the ``[cobaya]`` extra. In a cobaya input::

    likelihood:
      ksztri_infer.inference.cobaya_adapter.KSZTrispectrumLikelihood:
        likelihood_file: likelihoods/example_power_law.yaml
    params: ...            # or build everything with cobaya_info(likelihood_file)

The likelihood reads the free parameters of the likelihood file; its fixed parameters,
derived linear maps, templates, covariance correction and external terms come from the
file. ``logp`` returns ln L (no prior densities: cobaya applies the priors of ``params``),
−inf outside the templates' ranges and the file's linear constraints (which cobaya's
``params`` cannot express). ``include_prior: true`` adds the file's prior densities too.
:func:`cobaya_info` turns the file's priors into a cobaya ``params`` block.
"""

from __future__ import annotations

import math

import numpy as np

from .analysis import load_analysis

__all__ = ["KSZTrispectrumLikelihood", "cobaya_info", "cobaya_params", "COBAYA_AVAILABLE"]

try:
    from cobaya.likelihood import Likelihood as _CobayaLikelihood

    COBAYA_AVAILABLE = True
except ImportError:  # the [cobaya] extra is not installed
    _CobayaLikelihood = object
    COBAYA_AVAILABLE = False

_NAME = "ksztri_infer.inference.cobaya_adapter.KSZTrispectrumLikelihood"


def cobaya_params(analysis) -> dict:
    """cobaya ``params`` for the free parameters of a likelihood file (priors translated)."""
    space = analysis.likelihood.space
    out = {}
    for n in space.free:
        p = space.priors[n]
        if p.kind == "uniform":
            prior = {"min": p.a, "max": p.b}
        elif p.kind == "gauss":
            prior = {"dist": "norm", "loc": p.a, "scale": p.b}
        else:
            prior = {"dist": "loguniform", "a": p.a, "b": p.b}
        lo, hi = p.box()
        ref = p.centre()
        out[n] = {"prior": prior, "ref": ref,
                  "proposal": 0.05 * (p.b if p.kind == "gauss" else (hi - lo)),
                  "latex": space.labels.get(n, n)}
    return out


def cobaya_info(likelihood_file, measurement=None) -> dict:
    """A cobaya input dict (likelihood + params) for a likelihood file."""
    a = load_analysis(likelihood_file, measurement=measurement)
    lk = {"likelihood_file": str(likelihood_file)}
    if measurement is not None:
        lk["measurement"] = str(measurement)
    return {"likelihood": {_NAME: lk}, "params": cobaya_params(a)}


class KSZTrispectrumLikelihood(_CobayaLikelihood):
    """The package's C_L^KK likelihood for cobaya (module doc; defaults in
    ``KSZTrispectrumLikelihood.yaml`` next to this module)."""

    # values live in KSZTrispectrumLikelihood.yaml (cobaya refuses both)
    likelihood_file: str | None
    measurement: str | None
    include_prior: bool

    def initialize(self):
        if not self.likelihood_file:
            raise ValueError("KSZTrispectrumLikelihood needs likelihood_file")
        self._analysis = load_analysis(self.likelihood_file, measurement=self.measurement)
        self._lik = self._analysis.likelihood

    def get_can_support_params(self):
        return list(self._lik.free)

    def logp(self, **params_values):
        params_values.pop("_derived", None)
        lik = self._lik
        v = lik.values(np.array([float(params_values[n]) for n in lik.free]))
        if self.include_prior:
            lp = lik.logprior_v(v)
            if lp == -math.inf:
                return -math.inf
            return lp + lik.loglike_v(v)
        if not lik.in_support_v(v):
            return -math.inf
        return lik.loglike_v(v)
