"""``python -m gateway`` is ``damper-gateway``."""

import sys

from gateway.cli import main

sys.exit(main())
