"""The wire contract between processes (floor 1, imports nothing of the project): key
expressions, typed messages with their codec, Zenoh sessions and the QoS of each stream."""
