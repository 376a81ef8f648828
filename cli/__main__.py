"""``python -m tunnelclean_cli``: the same command line as the ``tunnelclean`` script."""
import sys

from tunnelclean_cli.commands import app

if __name__ == "__main__":    # not when a spawned worker process imports this as __mp_main__
    sys.exit(app())
