"""``python -m segtopo`` runs the command line."""

import sys

from segtopo.cli import main

sys.exit(main())
