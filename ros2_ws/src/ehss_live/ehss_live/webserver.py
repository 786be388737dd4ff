"""The dashboard's static HTTP server (standard library only; no network access needed).

Serves the files of ``web/`` (the page, its scripts and the vendored uPlot) and ``/config.json``,
which tells the page where the Foxglove WebSocket server is and which rig namespace to show.
"""

from __future__ import annotations

import ipaddress
import json
import socket
import threading
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any


def web_root() -> Path:
    """Folder holding the dashboard page (next to this module; the installed share/ copy otherwise)."""
    here = Path(__file__).resolve().parent / 'web'
    if (here / 'index.html').is_file():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory('ehss_live')) / 'web'


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and names that resolve only to them (``localhost``)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


class _Handler(SimpleHTTPRequestHandler):
    config: bytes = b'{}'

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        if self.path.split('?', 1)[0] == '/config.json':
            self.send_response(200)
            self.send_header('Content-Type', 'application/json')
            self.send_header('Content-Length', str(len(self.config)))
            self.send_header('Cache-Control', 'no-store')
            self.end_headers()
            self.wfile.write(self.config)
            return
        super().do_GET()

    def end_headers(self) -> None:
        self.send_header('Cache-Control', 'no-store')
        super().end_headers()

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - quiet
        return


class DashboardServer:
    """``ThreadingHTTPServer`` on ``host:port`` (0 = any free port) in a daemon thread."""

    def __init__(self, host: str, port: int, config: dict[str, Any], root: Path | None = None) -> None:
        root = root or web_root()
        handler = type('DashboardHandler', (_Handler,), {'config': json.dumps(config).encode()})
        ThreadingHTTPServer.address_family = socket.AF_INET6 if ':' in host else socket.AF_INET
        self.httpd = ThreadingHTTPServer((host, port), partial(handler, directory=str(root)))
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        self.host = host
        self._thread = threading.Thread(target=self.httpd.serve_forever, name='dashboard-http', daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        h = f'[{self.host}]' if ':' in self.host else self.host
        return f'http://{h}:{self.port}/'

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
