"""pricemaker, the application (the top floor): the command line, the in-process run,
the orchestration of ``pricemaker run``, the report, the sweep, the held-out evaluation
and the other players' validation. It imports the services' packages; none imports it.
"""

__version__ = "0.1.0"
