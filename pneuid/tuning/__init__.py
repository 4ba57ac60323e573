"""Tuning: gains of the pressure loops (PI, lead, notch, modified Smith predictor K and ε) and of the
position loop, by CasADi/IPOPT on the exact-delay linear design model, verified by analysis.

* :mod:`pneuid.tuning.model` -- the linear design model, numeric and symbolic;
* :mod:`pneuid.tuning.spec` -- the tuning spec (targets, presets case1/case2/case3/beyond);
* :mod:`pneuid.tuning.tuner` -- :func:`tune`: both stages, robust corners and the cache (``pneuid tune`` is
  :mod:`pneuid.cli.tune`);
* :mod:`pneuid.tuning.pressure`, :mod:`pneuid.tuning.position` -- the two stages' NLPs;
* :mod:`pneuid.tuning.nlp` -- the NLP scaffolding (variables, constraints, IPOPT, multistart);
* :mod:`pneuid.tuning.verify` -- the verification on the sampled loop and the targets' checks.
"""

from __future__ import annotations

__all__ = ["tune", "TuneResult", "TuneSpec", "load_spec", "preset", "DesignModel", "ValveTiming"]


def __getattr__(name: str):  # lazy: importing pneuid.tuning stays cheap
    if name in ("tune", "TuneResult"):
        from pneuid.tuning import tuner

        return getattr(tuner, name)
    if name in ("TuneSpec", "load_spec", "preset"):
        from pneuid.tuning import spec

        return getattr(spec, name)
    if name in ("DesignModel", "ValveTiming"):
        from pneuid.tuning import model

        return getattr(model, name)
    raise AttributeError(name)
