"""A run watched while it goes: ``formation view`` (view.py, a Foxglove WebSocket server fed
from Zenoh, behind the front of foxglove_ws.py) and ``formation replay`` (replay.py, a log's
messages back onto Zenoh at their recorded pace)."""
