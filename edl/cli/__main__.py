"""``python -m edl.cli``: the ``moc-sim`` command line."""

import sys

from edl.cli import main

sys.exit(main())
