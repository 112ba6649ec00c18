"""``python -m sandbox`` runs the command line."""

import sys

from sandbox.cli import main

sys.exit(main())
