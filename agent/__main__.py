"""``python -m agent --run RUN --id I [--connect ENDPOINT]``: one agent process."""

import sys

from tools.cli import main

sys.exit(main(["agent", *sys.argv[1:]]))
