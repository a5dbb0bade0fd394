"""``dsmfnnc-live``: the loop served to the Foxglove app over its WebSocket protocol (issue 21)."""
