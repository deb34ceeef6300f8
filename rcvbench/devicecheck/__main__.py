"""``python -m rcvbench.devicecheck``: the one-command GPU check (see the package docstring)."""

import sys

from rcvbench.devicecheck.driver import main

sys.exit(main())
