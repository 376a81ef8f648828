"""Baselines that run through the same denoise pipeline as the network: SOR, radius outlier
removal, a hand-coded geometric filter and the stacked ensemble."""
from __future__ import annotations

__all__ = ["build_baseline"]


def build_baseline(spec):
    """The baseline named by a :class:`tunnelclean.denoise.methods.MethodSpec`."""
    from tunnelclean.errors import ConfigError

    o = spec.opts
    if spec.method == "sor":
        from tunnelclean.baselines.filters import SORFilter

        return SORFilter(o.get("sor_k", 10), o.get("sor_sigma", 1.0))
    if spec.method == "radius":
        from tunnelclean.baselines.filters import RadiusFilter

        return RadiusFilter(o.get("radius_nb", 8), o.get("radius_r", 0.1))
    if spec.method == "geometric":
        from tunnelclean.baselines.geometric import GeometricFilter

        scheme = o.get("scheme") or ("dpt" if spec.model == "dpt" else "wuxi")
        return GeometricFilter(o.get("geometric_threshold", 0.05), scheme=scheme)
    if spec.method == "ensemble":
        from tunnelclean.baselines.ensemble import EnsembleMethod
        from tunnelclean.model.store import resolve_model_dir

        name = o.get("ensemble_model") or f"ensemble-{spec.model}"
        return EnsembleMethod(resolve_model_dir(name))
    raise ConfigError(f"unknown method {spec.method!r}")
