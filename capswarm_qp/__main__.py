"""``python -m capswarm_qp`` runs the command line."""

import sys

from .interfaces.cli import main

sys.exit(main())
