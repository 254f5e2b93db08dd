"""``python -m world CONFIG [--run RUN] ...``: the world process."""

import sys

from tools.cli import main

sys.exit(main(["world", *sys.argv[1:]]))
