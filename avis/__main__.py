"""``python -m avis`` runs the ``avis`` command."""
import sys

from avis.cli.main import main

sys.exit(main())
