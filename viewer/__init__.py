"""The live view: gateway keys in, Rerun out (``pricemaker view``).

:mod:`viewer.model` turns samples into time series (pure), :mod:`viewer.sink` writes them
to Rerun in batches, :mod:`viewer.blueprint` lays the viewer out, :mod:`viewer.service`
is the process (Zenoh subscriptions on ring buffers, so a slow view never slows the loop).
The emulator, bidder and trainer know nothing of Rerun.
"""
