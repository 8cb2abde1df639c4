"""``python -m metadeform``: the command line (:func:`metadeform.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
