"""Defaults shared by the core, the parameter models and the command line (no heavy imports)."""
from __future__ import annotations

__all__ = ["DEFAULT_MODEL"]

#: The shipped default model: 4 classes (lining, pavement / track bed, noise, ancillary), trained
#: on every tunnel kind and sensor of the ``any`` preset. ``wuxi`` and ``dpt`` stay as the
#: reproduction of the method's paper.
DEFAULT_MODEL = "tunnel"
