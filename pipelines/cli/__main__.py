"""``python -m pipelines.cli``: the same as the ``microdisp`` command."""

import sys

from pipelines.cli import main

sys.exit(main())
