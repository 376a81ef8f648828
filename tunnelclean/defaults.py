"""Defaults shared by the core, the parameter models and the command line (no heavy imports)."""
from __future__ import annotations

__all__ = ["DEFAULT_MODEL", "DEFAULT_REPORT_POINTS"]

#: The shipped default model: 4 classes (lining, pavement / track bed, noise, ancillary), trained
#: on every tunnel kind and sensor of the ``any`` preset, then fine-tuned on ``any`` and
#: ``any-rough`` (rough rock, line scanners). ``wuxi`` and ``dpt`` stay as the reproduction of
#: the method's paper.
DEFAULT_MODEL = "tunnel"

#: Points drawn at most in each 3D view (raw, cleaned) of an inspection's report.html: the page
#: carries about 17 bytes a point a view beside plotly.js (4.8 MB).
DEFAULT_REPORT_POINTS = 200_000
