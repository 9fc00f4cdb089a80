"""Echo peer for the loopback round-trip benchmark: answers each ping with a pong."""

from __future__ import annotations

import sys
import threading

from gateway.session import QOS, ZenohConfig, open_session


def main() -> None:
    endpoint = sys.argv[1]
    done = threading.Event()
    with open_session(ZenohConfig(connect=(endpoint,))) as session:
        pub = session.declare_publisher("bench/pong", **QOS["market"].publisher_kwargs())

        def on_ping(sample) -> None:
            if sample.payload.to_bytes() == b"stop":
                done.set()
            else:
                pub.put(sample.payload.to_bytes())

        sub = session.declare_subscriber("bench/ping", on_ping)
        token = session.liveliness().declare_token("bench/alive/echo")
        done.wait(120)
        token.undeclare()
        sub.undeclare()


if __name__ == "__main__":
    main()
