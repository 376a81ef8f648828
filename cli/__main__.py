"""``python -m tunnelclean_cli``: the same command line as the ``tunnelclean`` script."""
import sys

from tunnelclean_cli.commands import app

sys.exit(app())
