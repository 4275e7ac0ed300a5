"""``python -m dea_fenicsx``."""

import sys

from dea_fenicsx.cli import main

sys.exit(main())
