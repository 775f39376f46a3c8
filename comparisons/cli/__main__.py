"""`python -m comparisons.cli ARGS` runs `slide ARGS`."""

import sys

from comparisons.cli.main import main

sys.exit(main())
