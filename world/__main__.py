"""``python -m world CONFIG [--run RUN] ...``: the world process."""

import sys

from world.main import main

sys.exit(main())
