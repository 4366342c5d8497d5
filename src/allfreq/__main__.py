"""``python -m allfreq``: the command-line tool (:mod:`allfreq.cli`)."""

import sys

from .cli import main

sys.exit(main())
