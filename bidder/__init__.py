"""The bidder: price-taker MPC supervisor, shield (and, later, policy, blend, reward and
the bidder service)."""
