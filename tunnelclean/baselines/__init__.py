"""Baselines that run through the same denoise pipeline as the network: SOR, radius outlier
removal, a hand-coded geometric filter and the stacked ensemble. Each has a constructor of a
:class:`tunnelclean.denoise.methods.MethodSpec` here, which its entry in the method table
(:mod:`tunnelclean_schemas.methods`) names; parameters a spec leaves out take the denoise
parameters' defaults."""
from __future__ import annotations

__all__ = ["build_baseline", "sor_filter", "radius_filter", "geometric_filter", "ensemble_method"]


def _options(spec) -> dict:
    from tunnelclean_schemas.denoise import BASELINE_DEFAULTS

    return {**BASELINE_DEFAULTS, **spec.opts}


def sor_filter(spec):
    """Statistical outlier removal (``sor_k`` neighbours, ``sor_sigma`` standard deviations)."""
    from tunnelclean.baselines.filters import SORFilter

    o = _options(spec)
    return SORFilter(o["sor_k"], o["sor_sigma"])


def radius_filter(spec):
    """Radius outlier removal (at least ``radius_nb`` neighbours within ``radius_r`` m)."""
    from tunnelclean.baselines.filters import RadiusFilter

    o = _options(spec)
    return RadiusFilter(o["radius_nb"], o["radius_r"])


def geometric_filter(spec):
    """The hand-coded robust-profile filter (residual threshold ``geometric_threshold`` m), in
    the scheme ``--model`` names (dpt, full, wuxi: evaluate passes its ``--scheme``), else
    wuxi (lining vs other)."""
    from tunnelclean.baselines.geometric import GeometricFilter
    from tunnelclean.labels import SCHEMES

    o = _options(spec)
    scheme = o.get("scheme") or (str(spec.model) if str(spec.model) in SCHEMES else "wuxi")
    return GeometricFilter(o["geometric_threshold"], scheme=scheme)


def ensemble_method(spec):
    """The stacked ensemble of ``ensemble_model``, else of ``--model``."""
    from pathlib import Path

    from tunnelclean.baselines.ensemble import EnsembleMethod, is_ensemble_dir
    from tunnelclean.model.store import resolve_model_dir

    o = _options(spec)
    name = o.get("ensemble_model")
    if not name:   # --model: an ensemble's own folder, or the scheme of a shipped one
        own = Path(str(spec.model))
        name = str(own) if is_ensemble_dir(own) else f"ensemble-{spec.model}"
    return EnsembleMethod(resolve_model_dir(name), trust_pickle=bool(o.get("trust_pickle")))


def build_baseline(spec):
    """The method a spec names, built by its entry in the method table (as
    :func:`tunnelclean.denoise.methods.build_method` builds it)."""
    from tunnelclean.denoise.methods import build_method

    return build_method(spec)
