"""The bidder (floor 4): MPC supervisors (price-taker and price-maker), the shield, the
learned controllers (blend, reward), the controller registry, the bidder core and service."""
