"""examples/minimal_agent.py with one deliberate fault, for the conformance kit's own test:

    python tests/data/broken_agent.py amax|hash ARGS...   (ARGS: the minimal agent's)

- ``amax``: the a_max bound one ulp low (agent i scales to nextafter(a_max, 0));
- ``hash``: splitmix64's first constant off by one in every draw of the message fates.
"""

import importlib.util
import math
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "minimal_agent.py"
spec = importlib.util.spec_from_file_location("minimal_agent", EXAMPLE)
agent = importlib.util.module_from_spec(spec)
spec.loader.exec_module(agent)
fault = sys.argv.pop(1)

if fault == "amax":
    law_command = agent.law_command

    def one_ulp_low(law, *args):
        return law_command({**law, "a_max": math.nextafter(law["a_max"], 0.0)}, *args)

    agent.law_command = one_ulp_low
elif fault == "hash":
    def wrong_mix(x):
        x = (x + 0x9E3779B97F4A7C16) & agent.MASK  # ...15 in splitmix64
        x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & agent.MASK
        x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & agent.MASK
        return x ^ (x >> 31)

    agent.mix = wrong_mix
else:
    sys.exit(f"broken_agent: unknown fault {fault!r} (amax or hash)")
sys.exit(agent.main())
