"""One exception tree for the whole package.

Every error a user can cause derives from :class:`TunnelcleanError`; errors about a file name the
file, say what is wrong with it and what to do, so the CLI can print them without a traceback.
"""
from __future__ import annotations

import contextlib

from pathlib import Path

__all__ = [
    "TunnelcleanError",
    "InputFileError",
    "MissingFileError",
    "UnsupportedFormatError",
    "CorruptFileError",
    "EmptyCloudError",
    "InvalidCoordinatesError",
    "ColumnCountError",
    "ConfigError",
    "MethodContractError",
    "ModelFileError",
    "ModelOutputError",
    "NotATunnelError",
    "OutputExistsError",
    "OutputLocationError",
    "OutputBusyError",
    "DiskFullError",
]


class TunnelcleanError(Exception):
    """Root of every error raised on purpose by tunnelclean."""


class InputFileError(TunnelcleanError):
    """A file given to tunnelclean cannot be used; the message names it and the problem."""

    def __init__(self, path: str | Path, problem: str, hint: str | None = None):
        self.path = Path(path)
        self.problem = problem
        self.hint = hint
        msg = f"{self.path}: {problem}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class MissingFileError(InputFileError, FileNotFoundError):
    """The file does not exist."""


class UnsupportedFormatError(InputFileError):
    """The file's extension is not one tunnelclean reads or writes."""


class CorruptFileError(InputFileError):
    """The file exists but cannot be decoded (truncated, corrupt, wrong content)."""


class EmptyCloudError(InputFileError):
    """The file holds no points."""


class InvalidCoordinatesError(InputFileError):
    """Coordinates are NaN or infinite."""


class ColumnCountError(InputFileError):
    """A text file's rows do not all have the same usable number of columns."""


class ConfigError(TunnelcleanError):
    """A parameter set or preset is invalid."""


class MethodContractError(TunnelcleanError):
    """A segmentation method lacks what the pipeline needs of it (its scheme, voxel size,
    features, describe() or predict()): refused when it is loaded, before any tile is read."""


class ModelFileError(InputFileError):
    """A model file is missing, corrupt or does not fit the requested use."""


class ModelOutputError(TunnelcleanError):
    """A network produced class scores that are not finite (damaged weights, diverged training)."""


class NotATunnelError(TunnelcleanError):
    """The cloud's shape is not that of a tunnel (plane, ball, too few points, too short)."""


@contextlib.contextmanager
def naming(path):
    """Name ``path`` in a :class:`NotATunnelError` raised inside: the geometry that finds the
    cloud is no tunnel works on arrays and does not know which file they came from."""
    try:
        yield
    except NotATunnelError as exc:
        msg = str(exc)
        if str(path) in msg:
            raise
        raise NotATunnelError(f"{path}: {msg}") from None


class OutputExistsError(TunnelcleanError):
    """An output path exists and overwriting was not asked for."""


class OutputLocationError(TunnelcleanError):
    """An output folder cannot be used where it was asked for: a file is in the way, it is not
    writable, or its disk has too little room for the outputs."""


class DiskFullError(OutputLocationError):
    """The disk (or the user's quota) filled while an output was written; the partial file is
    removed."""


class OutputBusyError(TunnelcleanError):
    """Another run is writing into the same output folder (it holds the folder's lock)."""
