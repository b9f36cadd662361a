"""``python -m foldquad.gcs``: the ``foldquad-gcs`` command."""

import sys

from foldquad.gcs.cli import main

sys.exit(main())
