"""tunnelclean: clean tunnel point clouds by semantic segmentation and measure the lining."""
from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "code_version"]


def code_version() -> str:
    """The package version plus the git commit of the source tree when it is a checkout."""
    from tunnelclean._version import code_version as _cv

    return _cv()
