"""The wire contract between processes: typed messages (and, later, keys and sessions)."""
