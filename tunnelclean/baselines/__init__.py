"""Baselines that run through the same denoise pipeline as the network: SOR, radius outlier
removal, a hand-coded geometric filter and the stacked ensemble."""
from __future__ import annotations

__all__ = ["build_baseline"]


def build_baseline(spec):
    """The baseline named by a :class:`tunnelclean.denoise.methods.MethodSpec` (parameters it
    leaves out take the denoise parameters' defaults)."""
    from tunnelclean.errors import ConfigError
    from tunnelclean_schemas.denoise import BASELINE_DEFAULTS

    o = {**BASELINE_DEFAULTS, **spec.opts}
    if spec.method == "sor":
        from tunnelclean.baselines.filters import SORFilter

        return SORFilter(o["sor_k"], o["sor_sigma"])
    if spec.method == "radius":
        from tunnelclean.baselines.filters import RadiusFilter

        return RadiusFilter(o["radius_nb"], o["radius_r"])
    if spec.method == "geometric":
        from tunnelclean.baselines.geometric import GeometricFilter

        scheme = o.get("scheme") or ("dpt" if spec.model == "dpt" else "wuxi")
        return GeometricFilter(o["geometric_threshold"], scheme=scheme)
    if spec.method == "ensemble":
        from pathlib import Path

        from tunnelclean.baselines.ensemble import EnsembleMethod, is_ensemble_dir
        from tunnelclean.model.store import resolve_model_dir

        name = o.get("ensemble_model")
        if not name:   # --model: an ensemble's own folder, or the scheme of a shipped one
            own = Path(str(spec.model))
            name = str(own) if is_ensemble_dir(own) else f"ensemble-{spec.model}"
        return EnsembleMethod(resolve_model_dir(name), trust_pickle=bool(o.get("trust_pickle")))
    raise ConfigError(f"unknown method {spec.method!r}")
