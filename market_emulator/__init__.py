"""The market side (floor 3): AEMO data, other players' offers, uniform-price clearing,
the battery plant, the in-process environment, the perfect-foresight oracle, the emulator
service and the real-feed adapter."""
