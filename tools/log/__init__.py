"""A run's MCAP log: what goes into it (recorder.py: wire messages to channels, with the
scene of scene.py, the diagnostics of diagnostics.py and the JSON Schemas of schema.py), the
recorder process (record_node.py), reading it back (reader.py, on recover.py, which reads a
log that is not whole) and the Foxglove layout of a run (layout.py)."""
