"""``python3 -m mponav``: the command line (see :mod:`mponav.cli.main`)."""

import sys

from mponav.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
