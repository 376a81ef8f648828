"""Class codes written to LAS (ASPRS LAS 1.4) and the class schemes models are trained on.

LAS codes: lining 64, pavement / track bed 2 (ground), noise 7 (low noise), ancillary components
(pipes, cables, brackets, rails, walkways) 65. A PDAL user keeps the lining with
``Classification[64:64]``. A scheme is an ordered list of classes (the model's output channels);
``codes[i]`` is the LAS code written for class ``i``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CLASS_CODES", "CLASS_NAMES", "COMPONENTS", "ClassScheme", "SCHEMES", "get_scheme"]

CLASS_CODES = {"lining": 64, "pavement": 2, "noise": 7, "ancillary": 65}

#: What each LAS code means, as the LAS 1.4 Classification Lookup VLR names it (15 characters
#: at most): written into every labelled LAS/LAZ so viewers show names, not numbers. Letters
#: and spaces only: laspy's parser of this VLR drops every other character.
CLASS_NAMES = {64: "lining", 65: "ancillary", 2: "pavement track", 7: "noise"}

#: Fine-grained component ids carried by synthetic samples (extra dimension ``component``).
COMPONENTS = {
    "lining": 0, "pavement": 1, "track_bed": 2, "rail": 3, "sleeper": 4, "pipe": 5, "cable": 6,
    "bracket": 7, "cable_tray": 8, "walkway": 9, "box": 10, "pole": 11, "noise_cluster": 12,
    "edge_noise": 13, "stray": 14, "joint": 15, "bolt_pocket": 16,
}

# what each component is, in the four base classes
_COMPONENT_CLASS = {
    "lining": "lining", "pavement": "pavement", "track_bed": "pavement", "rail": "ancillary",
    "sleeper": "ancillary", "pipe": "ancillary", "cable": "ancillary", "bracket": "ancillary",
    "cable_tray": "ancillary", "walkway": "ancillary", "box": "ancillary", "pole": "ancillary",
    "noise_cluster": "noise", "edge_noise": "noise", "stray": "noise",
    # joint grooves (1-2 cm) are part of the lining and below any model's voxel size; bolt
    # pockets (recesses of 8-18 cm) are not the intrados surface a deformation fit should use
    "joint": "lining", "bolt_pocket": "ancillary",
}


@dataclass(frozen=True)
class ClassScheme:
    """An ordered class list, the LAS code of each, and how base classes fold into it."""

    name: str
    classes: tuple[str, ...]
    codes: tuple[int, ...]
    fold: dict  # base class (lining/pavement/noise/ancillary) -> class name in this scheme
    keep: tuple[str, ...]  # classes kept in the clean output

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def index(self, name: str) -> int:
        return self.classes.index(name)

    def component_to_index(self) -> np.ndarray:
        """Lookup table: component id -> class index in this scheme."""
        lut = np.zeros(max(COMPONENTS.values()) + 1, dtype=np.int64)
        for comp, cid in COMPONENTS.items():
            lut[cid] = self.classes.index(self.fold[_COMPONENT_CLASS[comp]])
        return lut

    def codes_to_index(self, codes: np.ndarray) -> np.ndarray:
        """LAS class codes -> class indices (-1 for a code this scheme does not know)."""
        lut = np.full(256, -1, dtype=np.int64)
        for base, code in CLASS_CODES.items():
            lut[code] = self.classes.index(self.fold[base])
        for i, code in enumerate(self.codes):
            lut[code] = i
        return lut[np.asarray(codes, dtype=np.uint8)]

    def index_to_codes(self, index: np.ndarray) -> np.ndarray:
        return np.asarray(self.codes, dtype=np.uint8)[np.asarray(index)]

    def keep_mask(self, index: np.ndarray) -> np.ndarray:
        keep = np.zeros(self.num_classes, dtype=bool)
        for name in self.keep:
            keep[self.index(name)] = True
        return keep[np.asarray(index)]


SCHEMES = {
    "dpt": ClassScheme(
        name="dpt", classes=("pavement", "lining", "noise"), codes=(2, 64, 7),
        fold={"lining": "lining", "pavement": "pavement", "noise": "noise", "ancillary": "noise"},
        keep=("pavement", "lining"),
    ),
    "wuxi": ClassScheme(
        name="wuxi", classes=("lining", "other"), codes=(64, 7),
        fold={"lining": "lining", "pavement": "other", "noise": "other", "ancillary": "other"},
        keep=("lining",),
    ),
    # what a filter tells: points kept (structure) and points removed
    "filter": ClassScheme(
        name="filter", classes=("lining", "noise"), codes=(64, 7),
        fold={"lining": "lining", "pavement": "lining", "noise": "noise", "ancillary": "noise"},
        keep=("lining",),
    ),
    "full": ClassScheme(
        name="full", classes=("lining", "pavement", "noise", "ancillary"), codes=(64, 2, 7, 65),
        fold={"lining": "lining", "pavement": "pavement", "noise": "noise", "ancillary": "ancillary"},
        keep=("lining", "pavement"),
    ),
}


def get_scheme(name: str) -> ClassScheme:
    try:
        return SCHEMES[name]
    except KeyError:
        from tunnelclean.errors import ConfigError

        raise ConfigError(f"unknown class scheme {name!r}; choose one of {sorted(SCHEMES)}") from None
