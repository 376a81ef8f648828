"""The ``tunnelclean`` command line (Typer), installed as ``tunnelclean_cli``. It is the face of
the package and may import the flows, so it lives outside the core package ``tunnelclean``."""
from __future__ import annotations

import os

# A quiet, offline console wherever the command is run from (not only through make): no
# anonymous usage data from Prefect's client or the local server it starts. Set before any
# import of Prefect; a user's own setting wins.
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

import logging  # noqa: E402

# Prefect's background services warn at the interpreter's exit while they flush the last events
# to the server ("WARNING EventsWorker: Still processing items"): noise after the command's own
# result, whatever its verbosity; their errors still show.
for _service in ("EventsWorker", "APILogWorker"):
    logging.getLogger(_service).setLevel(logging.ERROR)

from tunnelclean_cli.commands import app  # noqa: E402

__all__ = ["app"]
