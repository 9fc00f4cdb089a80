"""The market side: AEMO data, other players' offers, uniform-price clearing, the battery
plant, the in-process environment (and, later, the emulator service and feed adapter)."""
