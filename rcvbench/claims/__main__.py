"""``python -m rcvbench.claims [matrix ...]``: the ``rcvbench claims`` verb."""

import sys

from rcvbench.claims.command import main

sys.exit(main())
