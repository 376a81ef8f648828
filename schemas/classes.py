"""The class-code table: class codes written to LAS (ASPRS LAS 1.4), the synthetic component
ids, and the class schemes models are trained on (as data; :mod:`tunnelclean.labels` builds
them into ``ClassScheme`` objects).

LAS codes: lining 64, pavement / track bed 2 (ground), noise 7 (low noise), ancillary components
(pipes, cables, brackets, rails, walkways) 65. A PDAL user keeps the lining with
``Classification[64:64]``. A scheme is an ordered list of classes (the model's output channels);
``codes[i]`` is the LAS code written for class ``i``.
"""
from __future__ import annotations

from typing import Literal

from tunnelclean.io.las import CLASS_NAMES    # LAS code -> its name in the labelled output's VLR

__all__ = ["CLASS_CODES", "CLASS_NAMES", "COMPONENTS", "COMPONENT_CLASS", "SCHEME_TABLE",
           "SchemeName"]

CLASS_CODES = {"lining": 64, "pavement": 2, "noise": 7, "ancillary": 65}

#: Fine-grained component ids carried by synthetic samples (extra dimension ``component``).
COMPONENTS = {
    "lining": 0, "pavement": 1, "track_bed": 2, "rail": 3, "sleeper": 4, "pipe": 5, "cable": 6,
    "bracket": 7, "cable_tray": 8, "walkway": 9, "box": 10, "pole": 11, "noise_cluster": 12,
    "edge_noise": 13, "stray": 14, "joint": 15, "bolt_pocket": 16, "grain": 17, "streak": 18,
}

#: What each component is, in the four base classes.
COMPONENT_CLASS = {
    "lining": "lining", "pavement": "pavement", "track_bed": "pavement", "rail": "ancillary",
    "sleeper": "ancillary", "pipe": "ancillary", "cable": "ancillary", "bracket": "ancillary",
    "cable_tray": "ancillary", "walkway": "ancillary", "box": "ancillary", "pole": "ancillary",
    "noise_cluster": "noise", "edge_noise": "noise", "stray": "noise", "grain": "noise",
    "streak": "noise",
    # joint grooves (1-2 cm) are part of the lining and below any model's voxel size; bolt
    # pockets (recesses of 8-18 cm) are not the intrados surface a deformation fit should use
    "joint": "lining", "bolt_pocket": "ancillary",
}


#: The class schemes, by name: ordered classes, the LAS code of each, how the four base classes
#: fold into the scheme, and the classes the clean output keeps.
SCHEME_TABLE = {
    "dpt": dict(
        classes=("pavement", "lining", "noise"), codes=(2, 64, 7),
        fold={"lining": "lining", "pavement": "pavement", "noise": "noise", "ancillary": "noise"},
        keep=("pavement", "lining"),
    ),
    "wuxi": dict(
        classes=("lining", "other"), codes=(64, 7),
        fold={"lining": "lining", "pavement": "other", "noise": "other", "ancillary": "other"},
        keep=("lining",),
    ),
    # what a filter tells: points kept (structure) and points removed
    "filter": dict(
        classes=("lining", "noise"), codes=(64, 7),
        fold={"lining": "lining", "pavement": "lining", "noise": "noise", "ancillary": "noise"},
        keep=("lining",),
    ),
    "full": dict(
        classes=("lining", "pavement", "noise", "ancillary"), codes=(64, 2, 7, 65),
        fold={"lining": "lining", "pavement": "pavement", "noise": "noise", "ancillary": "ancillary"},
        keep=("lining", "pavement"),
    ),
}

#: A scheme a model is trained on and scored in (``filter`` is what a filter tells, not trained).
SchemeName = Literal["dpt", "wuxi", "full"]
