"""Echo peer for the loopback round-trip benchmark: answers each ping with a pong."""

from __future__ import annotations

import sys
import threading

from gateway.session import QOS, ZenohConfig, direct, open_session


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

        # On Zenoh's receiving thread, as the services' callbacks (gateway.session.direct);
        # a put from there is what Zenoh's own ping-pong examples do.
        sub = session.declare_subscriber("bench/ping", direct(on_ping))
        token = session.liveliness().declare_token("bench/alive/echo")
        done.wait(120)
        token.undeclare()
        sub.undeclare()


if __name__ == "__main__":
    main()
