"""``python -m resight.cli …`` is the ``resight`` command (eval all runs each experiment this way)."""

import sys

from resight.cli import main

sys.exit(main())
