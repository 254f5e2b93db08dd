"""The conformance kit (``formation conformance -- CMD ARGS...``): any agent program run
through a fixed set of scenes against a real world, each compared bit for bit with the
reference (docs/spec/README.md). ``scenes.py`` holds the scenes, ``kit.py`` runs them,
``compare.py`` says where two trajectories first differ."""
