"""Baselines run through the same denoise pipeline as the network (filled out by the baselines work)."""
from __future__ import annotations

__all__ = ["build_baseline"]


def build_baseline(spec):
    from tunnelclean.errors import ConfigError

    raise ConfigError(f"method {spec.method!r} is not available yet")
