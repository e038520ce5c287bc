"""``python -m protocol``: see ``protocol.dump``."""

import sys

from protocol.dump import main

sys.exit(main())
