"""The ``tunnelclean`` command line (Typer), installed as ``tunnelclean_cli``. It is the face of
the package and may import the flows, so it lives outside the core package ``tunnelclean``."""
from __future__ import annotations

from tunnelclean_cli.commands import app

__all__ = ["app"]
