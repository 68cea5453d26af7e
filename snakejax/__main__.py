"""``python -m snakejax``: the ``snakejax`` command."""

import sys

from .cli import main

sys.exit(main())
