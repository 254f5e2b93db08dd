"""Load and validate a scenario (a TOML file) into frozen dataclasses: ``world.scenario`` is
the one entry every other module imports.

This package is the only place that reads scenario files or ``--set`` overrides. Every error
is a ``ScenarioError`` whose message is one line naming the file (or the option), the key and
what would be valid. Assumptions of the paper that a scenario breaks are not errors: they
become ``Scenario.warnings`` and the run goes on.

- schema.py: the sections and keys a file may hold, the check of each value, ScenarioError;
- overrides.py: ``--set KEY=VALUE`` parsed and applied to the file's data;
- loading.py: ``load``, ``read``, ``from_data``, ``from_dict``: a file or its data into a
  ``Scenario`` (every table and the rules between keys checked);
- graph.py: the formation graph's Laplacian, offsets, target shape and spanning tree;
- assumptions.py: the paper's assumptions a valid scenario breaks, as its warnings.
"""

from world.scenario.graph import formation_offsets, has_spanning_tree, laplacian, target_shape
from world.scenario.loading import Scenario, from_data, from_dict, load, read
from world.scenario.overrides import apply_overrides, parse_override
from world.scenario.schema import (
    AGENT_KEYS,
    EDGE_KEYS,
    LINK_KEYS,
    PEER_LINK_KEYS,
    REQUIRED,
    SECTIONS,
    TOP_LEVEL,
    Field,
    ScenarioError,
)

__all__ = [
    "AGENT_KEYS", "EDGE_KEYS", "LINK_KEYS", "PEER_LINK_KEYS", "REQUIRED", "SECTIONS",
    "TOP_LEVEL", "Field", "Scenario", "ScenarioError", "apply_overrides", "formation_offsets",
    "from_data", "from_dict", "has_spanning_tree", "laplacian", "load", "parse_override",
    "read", "target_shape",
]
