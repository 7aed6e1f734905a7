"""``python -m tiltcas`` runs the CLI."""

import sys

from tiltcas.cli import main

sys.exit(main())
