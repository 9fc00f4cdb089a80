"""A real HTTP server on loopback that serves real AEMO report files in NEMWEB's
directory-listing layout, and can fail, stall or truncate on purpose."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass
class Faults:
    """What the server does wrong, per file name (each rule used up as it fires)."""

    fail: dict[str, int] = field(default_factory=dict)
    """name -> how many requests answer 503 first."""
    stall: dict[str, int] = field(default_factory=dict)
    """name -> how many requests stall (headers sent, then no body for ``stall_s``)."""
    truncate: dict[str, int] = field(default_factory=dict)
    """name -> how many requests send half the body, announcing the full length."""
    short_zip: dict[str, int] = field(default_factory=dict)
    """name -> how many requests send a cut zip with an honest (short) length."""
    stall_s: float = 3.0
    listing_fail: int = 0


class NemwebServer:
    """``files``: directory (e.g. ``Reports/Current/Public_Prices/``) -> {name: bytes}.
    Files can be added while it runs (a report "published")."""

    def __init__(self) -> None:
        self.files: dict[str, dict[str, bytes]] = {}
        self.faults = Faults()
        self.requests: list[str] = []
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:  # quiet
                pass

            def do_GET(self) -> None:  # noqa: N802
                server.requests.append(self.path)
                directory, _, name = self.path.lstrip("/").rpartition("/")
                directory += "/"
                with server._lock:
                    listing = dict(server.files.get(directory, {}))
                    f = server.faults
                if not name:
                    if f.listing_fail > 0:
                        f.listing_fail -= 1
                        self.send_error(503, "Service Unavailable")
                        return
                    self._send(200, server.listing(directory, listing).encode(), "text/html")
                    return
                data = listing.get(name)
                if data is None:
                    self.send_error(404, "Not Found")
                    return
                if server._use(f.fail, name):
                    self.send_error(503, "Service Unavailable")
                    return
                if server._use(f.stall, name):
                    self.send_response(200)
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    time.sleep(f.stall_s)
                    return
                if server._use(f.truncate, name):
                    self.send_response(200)
                    self.send_header("Content-Type", "application/x-zip-compressed")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data[: len(data) // 2])
                    self.close_connection = True
                    return
                if server._use(f.short_zip, name):
                    self._send(200, data[: len(data) * 2 // 3], "application/x-zip-compressed")
                    return
                self._send(200, data, "application/x-zip-compressed")

            def _send(self, code: int, body: bytes, ctype: str) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def _use(self, rule: dict[str, int], name: str) -> bool:
        with self._lock:
            n = rule.get(name, 0)
            if n > 0:
                rule[name] = n - 1
                return True
            return False

    def publish(self, directory: str, name: str, data: bytes) -> None:
        with self._lock:
            self.files.setdefault(directory, {})[name] = data

    @staticmethod
    def listing(directory: str, files: dict[str, bytes]) -> str:
        """A page in the layout NEMWEB's server gives a directory."""
        rows = "".join(
            f' Monday, June  4, 2018  4:05 AM {len(data):12d} '
            f'<A HREF="/{directory}{name}">{name}</A><br>' for name, data in sorted(files.items()))
        return (f"<html><head><title>nemweb.com.au - /{directory}</title></head><body>"
                f"<H1>nemweb.com.au - /{directory}</H1><hr>\r\n\r\n<pre>"
                f'<A HREF="/{directory.rsplit("/", 2)[0]}/">[To Parent Directory]</A><br><br>'
                f"{rows}</pre><hr></body></html>")

    def __enter__(self) -> NemwebServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def main() -> None:
    """Serve a directory of real reports in NEMWEB's layout on loopback, releasing one
    more file every ``--every`` seconds (a stand-in for NEMWEB when there is no internet):

        python -m tests.market_emulator.nemweb_server --reports DIR --port 8080 --every 20
    """
    import argparse
    import io
    import zipfile
    from pathlib import Path

    from market_emulator.nemweb import DIRECTORIES

    ap = argparse.ArgumentParser(description=main.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reports", required=True, type=Path)
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--every", type=float, default=0.0,
                    help="seconds between releasing files (0: all at once)")
    args = ap.parse_args()
    files = []
    for p in sorted(args.reports.iterdir()):
        prefix = next((k for k in DIRECTORIES if p.name.upper().startswith(k)), None)
        if prefix is None:
            continue
        data = p.read_bytes()
        name = p.name
        if p.suffix.upper() == ".CSV":  # NEMWEB serves reports zipped
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr(p.name, data)
            data, name = buf.getvalue(), p.with_suffix(".zip").name
        files.append((DIRECTORIES[prefix], name, data))
    server = NemwebServer()
    server.httpd.server_close()
    server.httpd = ThreadingHTTPServer(("127.0.0.1", args.port), server.httpd.RequestHandlerClass)
    server.url = f"http://127.0.0.1:{args.port}"
    server._thread = threading.Thread(target=server.httpd.serve_forever, daemon=True)
    with server:
        print(f"NEMWEB stand-in at {server.url} ({len(files)} reports)", flush=True)
        for directory, name, data in files:
            server.publish(directory, name, data)
            print(f"published {directory}{name}", flush=True)
            time.sleep(args.every)
        while True:
            time.sleep(3600)


if __name__ == "__main__":
    main()
