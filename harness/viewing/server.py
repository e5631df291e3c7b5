"""The rerun web viewer and gRPC server (``rerun --serve-web``), bound to 127.0.0.1 only, and
waiting on it until Ctrl-C or SIGTERM so that it never outlives this process."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType
from typing import IO

from harness.viewing.rrd import rerun_cli


def _free_loopback_ports(count: int, taken: Sequence[int] = ()) -> list[int]:
    """``count`` distinct free loopback ports, none of them in ``taken``.

    The probe sockets stay bound until all are chosen: probing one port at a time let the
    system hand the same port out twice (seen once in CI: the gRPC and web ports collided).
    """
    with contextlib.ExitStack() as stack:
        ports: list[int] = []
        while len(ports) < count:
            probe = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            probe.bind(("127.0.0.1", 0))
            port = int(probe.getsockname()[1])
            if port not in taken:
                ports.append(port)
        return ports


def viewer_url(web_port: int, grpc_port: int) -> str:
    """Address of the web viewer, pointed at the gRPC server that holds the recordings."""
    data_source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{web_port}/?url={data_source}"


@dataclass
class ViewerServer:
    """A running rerun web viewer and gRPC server (``rerun --serve-web``) on 127.0.0.1.

    Attributes:
        process: the rerun CLI process.
        url: the web viewer's address, to open in a browser.
        grpc_url: where SDKs send recordings (``rerun+http://127.0.0.1:PORT/proxy``).
        grpc_port, web_port: the two loopback ports it listens on.
        log: the server's stderr (a temporary file, so a long session never fills a pipe).
    """

    process: subprocess.Popen[bytes]
    url: str
    grpc_url: str
    grpc_port: int
    web_port: int
    log: IO[bytes]

    def log_tail(self, characters: int = 2000) -> str:
        """The end of the server's stderr."""
        self.log.seek(0)
        return self.log.read().decode(errors="replace")[-characters:]

    def close(self) -> None:
        """End the server (SIGTERM, then SIGKILL after 10 s)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()


def _accepts_connections(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.settimeout(0.5)
        return probe.connect_ex(("127.0.0.1", port)) == 0


def start_viewer_server(
    grpc_port: int | None = None, web_port: int | None = None, timeout_s: float = 30.0
) -> ViewerServer:
    """Start the rerun web viewer and its gRPC server, both bound to 127.0.0.1 only.

    The server starts empty: recordings are streamed to ``grpc_url``. (Handing it the ``.rrd``
    file instead makes rerun 0.41 follow the file for appended data, which keeps a core busy.)
    Free loopback ports are chosen when none are given. The caller ends it with ``close()``.

    Raises:
        RuntimeError: the server exited or did not listen within ``timeout_s``.
        ValueError: the two ports given are the same.
    """
    if grpc_port and web_port and grpc_port == web_port:
        raise ValueError(f"the gRPC and web ports must differ, both are {grpc_port}")
    given = [port for port in (grpc_port, web_port) if port]
    free = iter(_free_loopback_ports(2 - len(given), taken=given))
    grpc_port = grpc_port or next(free)
    web_port = web_port or next(free)
    command = [
        str(rerun_cli()), "--serve-web", "--bind", "127.0.0.1",
        "--port", str(grpc_port), "--web-viewer-port", str(web_port),
    ]
    log = tempfile.TemporaryFile(prefix="fpilco_rerun_server_")  # noqa: SIM115 (closed by close())
    process = subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log
    )
    server = ViewerServer(process, viewer_url(web_port, grpc_port),
                          f"rerun+http://127.0.0.1:{grpc_port}/proxy", grpc_port, web_port, log)
    deadline = time.monotonic() + timeout_s
    while not (_accepts_connections(grpc_port) and _accepts_connections(web_port)):
        if process.poll() is not None or time.monotonic() > deadline:
            error = server.log_tail()
            server.close()
            raise RuntimeError(f"the rerun viewer server did not start: {error}")
        time.sleep(0.1)
    return server


def _interrupt_on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def wait_until_interrupted(server: ViewerServer) -> None:
    """Print the viewer URL and block until Ctrl-C (or until the server exits), then end it.

    SIGTERM is handled like Ctrl-C meanwhile, so the server never outlives this process.
    """
    print(f"rerun web viewer (127.0.0.1 only): {server.url}\npress Ctrl-C to stop", flush=True)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous_handler = (
        signal.signal(signal.SIGTERM, _interrupt_on_sigterm) if in_main_thread else None
    )
    tail = ""
    try:
        while server.process.poll() is None:
            time.sleep(0.5)
        tail = server.log_tail()  # it ended by itself; close() closes its log
    finally:
        server.close()
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous_handler)
    if server.process.returncode not in (0, -signal.SIGTERM):
        raise RuntimeError(f"the rerun viewer server exited with {server.process.returncode}: "
                           f"{tail}")
