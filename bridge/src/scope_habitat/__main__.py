"""`python -m scope_habitat`: the bridge's command line (see :mod:`scope_habitat.cli`)."""

import sys

from .cli import main

sys.exit(main())
