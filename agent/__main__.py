"""``python -m agent --run RUN --id I [--connect ENDPOINT]``: one agent process."""

import sys

from agent.main import main

sys.exit(main())
