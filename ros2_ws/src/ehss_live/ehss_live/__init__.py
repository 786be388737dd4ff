"""Live view of an ehss-hil rig (Foxglove bridge, dashboard)."""
