"""Class schemes and label mappings: a scheme is an ordered list of classes (a model's output
channels) with the LAS code written for each; ``codes[i]`` is the code of class ``i``. The
schemes themselves are data, the class-code table of :mod:`tunnelclean_schemas.classes`."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tunnelclean.errors import ConfigError
from tunnelclean_schemas.classes import CLASS_CODES, COMPONENT_CLASS, COMPONENTS, SCHEME_TABLE

__all__ = ["ClassScheme", "SCHEMES", "get_scheme", "parse_labels"]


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
            lut[cid] = self.classes.index(self.fold[COMPONENT_CLASS[comp]])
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


#: Every scheme of the class-code table, by name.
SCHEMES = {name: ClassScheme(name=name, **spec) for name, spec in SCHEME_TABLE.items()}


def get_scheme(name: str) -> ClassScheme:
    try:
        return SCHEMES[name]
    except KeyError:
        raise ConfigError(f"unknown class scheme {name!r}; choose one of {sorted(SCHEMES)}") from None


def parse_labels(spec: str, scheme: ClassScheme) -> Callable[[np.ndarray], np.ndarray]:
    """A function mapping a cloud's classification values to class indices of ``scheme``:
    ``"codes"`` reads LAS class codes, ``"0:other,1-6:lining"`` maps values (or ranges) to
    class names (unlisted values -> -1)."""
    if spec == "codes":
        return scheme.codes_to_index
    lut = np.full(65536, -1, dtype=np.int64)
    hint = (f"give VALUES:CLASS pairs, e.g. '0:other,1-6:lining', with classes of scheme "
            f"{scheme.name!r}: {', '.join(scheme.classes)}")
    for part in spec.split(","):
        try:
            vals, name = part.split(":")
            lo, hi = (int(v) for v in vals.split("-")) if "-" in vals else (int(vals),) * 2
        except ValueError:
            raise ConfigError(f"--labels {spec!r}: {part!r} is not VALUES:CLASS; {hint}") from None
        if not 0 <= lo <= hi <= 65535:
            raise ConfigError(f"--labels {spec!r}: {vals!r} is not a range of values 0-65535")
        if name.strip() not in scheme.classes:
            raise ConfigError(f"--labels {spec!r}: no class {name.strip()!r}; {hint}")
        lut[lo:hi + 1] = scheme.index(name.strip())
    return lambda codes: lut[np.asarray(codes, dtype=np.int64)]
