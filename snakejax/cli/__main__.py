"""``python -m snakejax.cli``: the ``snakejax`` command."""

import sys

from . import main

sys.exit(main())
