"""A cloud's up direction: the axis its coordinates call up (``--up``), as a unit vector. The
geometry (the axis fit, the section frame) turns on it, and the parameter models check a
``--up`` with it before any work."""
from __future__ import annotations

import numpy as np

__all__ = ["up_axis_vector"]

_NAMED_UP = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0),
             "-x": (-1.0, 0.0, 0.0), "-y": (0.0, -1.0, 0.0), "-z": (0.0, 0.0, -1.0)}


def up_axis_vector(spec) -> tuple[float, float, float]:
    """A cloud's up direction as a unit vector: None or "z" for +z, "x", "y", "-x", "-y", "-z",
    or three numbers ("0,1,0" or a sequence)."""
    if spec is None:
        return _NAMED_UP["z"]
    given = spec
    if isinstance(spec, str):
        key = spec.strip().lower().replace("+", "")
        if key in _NAMED_UP:
            return _NAMED_UP[key]
        try:
            spec = [float(v) for v in key.split(",")]
        except ValueError:
            raise ValueError(f"up axis {spec!r}: give x, y, z, -x, -y, -z or three numbers "
                             "such as 0,1,0") from None
    try:
        v = np.asarray(spec, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        v = np.zeros(0)
    big = float(np.max(np.abs(v))) if v.shape == (3,) and np.all(np.isfinite(v)) else 0.0
    if big == 0.0:
        raise ValueError(f"up axis {given!r}: need three finite numbers, not all zero")
    # scale by the largest component first: 1e200 would overflow the norm, 1e-10 is a direction too
    v = v / big
    return tuple(float(c) for c in v / np.linalg.norm(v))
