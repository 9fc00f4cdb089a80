"""The Rerun viewer as a child process: a native window (``spawn``) or the web viewer
(``serve-web``), on loopback unless told otherwise.

rerun-sdk's in-process servers (``serve_grpc``, ``serve_web_viewer``) take no address and
listen on every interface; the ``rerun`` binary takes ``--bind``. So the web viewer is
always that binary, bound to ``bind`` (``127.0.0.1`` by default, as the router; a run
that should be watched from another host says ``--web-listen 0.0.0.0``), and a view
connects to it over gRPC.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from foundation.processes import Child, start
from gateway.session import free_tcp_port

__all__ = ["LOOPBACK", "rerun_binary", "spawn_detached", "start_viewer"]

LOOPBACK = "127.0.0.1"


def rerun_binary() -> Path:
    """The Rerun viewer binary that rerun-sdk's wheel ships (its ``rerun`` script is a
    Python wrapper that would leave the binary running if only the wrapper were stopped)."""
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


def start_viewer(kind: str, web_port: int = 9090, *, bind: str = LOOPBACK
                 ) -> tuple[Child, str, str | None]:
    """A Rerun viewer: ``spawn`` (a native window, its gRPC server on a free port) or
    ``serve-web`` (the web viewer on ``web_port``, gRPC on a free port), both listening
    on ``bind`` only. Returns the child (stop it: :meth:`Child.stop`), the URL a view
    connects to, and the address a browser opens (serve-web)."""
    grpc_port = free_tcp_port()
    local = LOOPBACK if bind in ("0.0.0.0", "::") else bind
    url = f"rerun+http://{local}:{grpc_port}/proxy"
    if kind == "spawn":
        child = start("viewer", [str(rerun_binary()), "--port", str(grpc_port), "--bind", bind,
                                 "--hide-welcome-screen", "--expect-data-soon"])
        return child, url, None
    child = start("viewer", [str(rerun_binary()), "--serve-web", "--bind", bind,
                             "--port", str(grpc_port), "--web-viewer-port", str(web_port),
                             "--server-memory-limit", "1GB"])
    return child, url, f"http://{local}:{web_port}/?url={url}"


def spawn_detached(bind: str = LOOPBACK) -> str:
    """A native viewer window that outlives the view (as ``rr.spawn`` leaves it), its
    gRPC server on a free port of ``bind``; the URL to connect to. A binary that cannot
    open a window exits; the view then logs into the void, the run never affected."""
    grpc_port = free_tcp_port()
    try:
        subprocess.Popen([str(rerun_binary()), "--port", str(grpc_port), "--bind", bind,
                          "--hide-welcome-screen", "--expect-data-soon"],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:
        pass
    local = LOOPBACK if bind in ("0.0.0.0", "::") else bind
    return f"rerun+http://{local}:{grpc_port}/proxy"
