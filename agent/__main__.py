"""``python -m agent --run RUN --id I [--connect ENDPOINT]``: one agent process."""

import sys

from agent.lifeline import bind_to_parent

bind_to_parent()  # before the heavy imports: a launcher that dies meanwhile takes us along
try:
    from agent.main import main
except KeyboardInterrupt:  # SIGTERM, or the launcher's end, while importing: no traceback
    sys.exit(130)

sys.exit(main())
