"""Opening recordings: the native viewer, the web viewer on localhost, and live streaming.

* :func:`view` opens a ``.rrd`` in the native Rerun viewer when a display exists and
  otherwise prints how to open it (copy it to a machine with a display, or serve it).
* :class:`WebServer` serves a recording to Rerun's web viewer on 127.0.0.1 only: a small
  HTTP server (in this process) serves the file itself, with the CORS header the web viewer
  needs, and ``rerun --serve-web --bind 127.0.0.1`` (the binary shipped in the rerun-sdk
  wheel, a child process) serves the viewer page, pointed at the file with
  ``?url=http://127.0.0.1:<data port>/<name>.rrd``. From another machine, forward both
  ports: ``ssh -L 9090:127.0.0.1:9090 -L 9091:127.0.0.1:9091 host``.
* Live: start a viewer first (``rerun``, or ``rerun --serve-web --bind 127.0.0.1`` for a
  browser), then track with ``RerunSink(..., connect="rerun+http://127.0.0.1:9876/proxy")``;
  the viewer shows the frames as they are tracked.
"""

from __future__ import annotations

import http.server
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
import webbrowser
from pathlib import Path
from typing import Callable

from immmot.errors import InputError

LOCALHOST = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
DEFAULT_DATA_PORT = 9091


def rerun_binary() -> str:
    """Path of the ``rerun`` executable shipped with the rerun-sdk wheel (not the Python wrapper)."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env:
        return env
    try:
        import rerun_cli

        base = Path(rerun_cli.__file__).parent
        for cand in (base / "Rerun.app" / "Contents" / "MacOS" / "Rerun", base / "rerun", base / "rerun.exe"):
            if cand.is_file():
                return str(cand)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found:
        return found
    raise InputError("the rerun viewer binary was not found; install the project (`make install`) or rerun-sdk")


def has_display() -> bool:
    """Whether a native window can be opened (a running X11 / Wayland session on Linux)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _check_recording(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such recording")
    if p.suffix != ".rrd":
        raise InputError(f"{p}: not a Rerun recording (.rrd)")
    return p


def recordings_of(path: str | os.PathLike) -> list[Path]:
    """The recordings a path names: a ``.rrd`` file, or every ``.rrd`` of a folder (the
    one-recording-per-scene layout of ``--rrd-per-scene``), sorted by name."""
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix == ".rrd" and f.is_file())
        if not files:
            raise InputError(f"{p}: folder holds no recordings (.rrd)")
        return files
    return [_check_recording(p)]


def open_instructions(path: str | os.PathLike) -> str:
    p = Path(path)
    if p.is_dir():  # one recording per scene: open them all
        p = p / "*.rrd"
    return (f"no display here: to look at {p}\n"
            f"  * on a machine with a display: `pip install rerun-sdk==0.41.*` and run `rerun {p.name}` "
            f"(or `immmot view {p.name}`), or drag the file into the viewer at https://rerun.io/viewer (0.41);\n"
            f"  * or serve it from here: `immmot view {p} --web`, then on your machine "
            f"`ssh -L {DEFAULT_WEB_PORT}:127.0.0.1:{DEFAULT_WEB_PORT} -L {DEFAULT_DATA_PORT}:127.0.0.1:{DEFAULT_DATA_PORT} "
            f"<this host>` and open the URL it prints.")


def free_port(host: str = LOCALHOST) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class _FileHandler(http.server.BaseHTTPRequestHandler):
    """Serves the given files, each at ``/<its name>``, with the CORS header the web viewer needs."""

    routes: dict[str, Path]

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - quiet
        pass

    def _cors(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Allow-Methods", "GET, HEAD, OPTIONS")
        self.send_header("Access-Control-Allow-Headers", "*")

    def do_OPTIONS(self) -> None:  # noqa: N802
        self.send_response(204)
        self._cors()
        self.end_headers()

    def _head(self) -> Path | None:
        file = self.routes.get(urllib.parse.unquote(urllib.parse.urlsplit(self.path).path))
        if file is None:
            self.send_response(404)
            self._cors()
            self.send_header("Content-Length", "0")
            self.end_headers()
            return None
        self.send_response(200)
        self._cors()
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Length", str(file.stat().st_size))
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        return file

    def do_HEAD(self) -> None:  # noqa: N802
        self._head()

    def do_GET(self) -> None:  # noqa: N802
        file = self._head()
        if file is not None:
            with open(file, "rb") as f:
                try:
                    shutil.copyfileobj(f, self.wfile, 1 << 20)
                except (BrokenPipeError, ConnectionResetError):
                    pass


class WebServer:
    """A recording (a ``.rrd``, or a folder of them: one recording each) served to Rerun's web
    viewer on 127.0.0.1 (see the module docstring).

    ``web_port`` / ``data_port``: 0 picks free ports. Use as a context manager, or call
    :meth:`start` and :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike, *, web_port: int = DEFAULT_WEB_PORT,
                 data_port: int = DEFAULT_DATA_PORT, host: str = LOCALHOST) -> None:
        self.files = [f.resolve() for f in recordings_of(path)]
        self.file = self.files[0]
        self.host = host
        self.web_port = int(web_port) or free_port(host)
        self._data_port = int(data_port)
        self._httpd: http.server.ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._proc: subprocess.Popen | None = None
        self._log: list[str] = []

    @property
    def data_port(self) -> int:
        return self._httpd.server_address[1] if self._httpd else self._data_port

    @property
    def data_urls(self) -> list[str]:
        return [f"http://{self.host}:{self.data_port}/{urllib.parse.quote(f.name)}" for f in self.files]

    @property
    def data_url(self) -> str:
        return self.data_urls[0]

    @property
    def page_url(self) -> str:
        return f"http://{self.host}:{self.web_port}/"

    @property
    def viewer_url(self) -> str:
        """The page with the recording: what a user opens in the browser."""
        return self.page_url + "?" + "&".join(f"url={urllib.parse.quote(u, safe='')}" for u in self.data_urls)

    def start(self, timeout: float = 20.0) -> WebServer:
        if len({f.name for f in self.files}) != len(self.files):
            raise InputError(f"{self.files[0].parent}: recordings with the same file name cannot be served together")
        handler = type("Handler", (_FileHandler,), {"routes": {"/" + f.name: f for f in self.files}})
        try:
            self._httpd = http.server.ThreadingHTTPServer((self.host, self._data_port), handler)
        except OSError as exc:
            raise InputError(f"cannot serve {self.file} on {self.host}:{self._data_port}: {exc}") from None
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="rrd-http", daemon=True)
        self._thread.start()
        cmd = [rerun_binary(), "--serve-web", "--bind", self.host, "--web-viewer-port", str(self.web_port),
               "--port", str(free_port(self.host)), *self.data_urls]
        env = dict(os.environ)
        env.setdefault("RERUN_ANALYTICS", "0")
        self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env=env, start_new_session=True, text=True, errors="replace")
        threading.Thread(target=self._drain, name="rerun-log", daemon=True).start()
        deadline = time.monotonic() + timeout
        while True:
            if self._proc.poll() is not None:
                out = "\n".join(self._log[-5:])
                self.close()
                raise InputError(f"the web viewer did not start (port {self.web_port} busy?): {out}")
            try:
                with urllib.request.urlopen(self.page_url, timeout=1.0) as r:
                    if r.status == 200:
                        return self
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.close()
                raise InputError(f"the web viewer did not answer on {self.page_url} within {timeout:.0f} s")
            time.sleep(0.1)

    def _drain(self) -> None:
        proc = self._proc
        if proc is None or proc.stdout is None:
            return
        for line in proc.stdout:
            self._log.append(line.rstrip())
            del self._log[:-50]

    def close(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGTERM)  # the group of the child we started (its own session)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> WebServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_web(path: str | os.PathLike, *, web_port: int = DEFAULT_WEB_PORT, data_port: int = DEFAULT_DATA_PORT,
              open_browser: bool = True, out: Callable[[str], None] = print) -> int:
    """Serve ``path`` to the web viewer on localhost until Ctrl-C; returns an exit code."""
    with WebServer(path, web_port=web_port, data_port=data_port) as srv:
        what = str(srv.file) if len(srv.files) == 1 else f"{len(srv.files)} recordings of {srv.file.parent}"
        out(f"serving {what} on 127.0.0.1 only: open {srv.viewer_url}")
        out(f"  (page on port {srv.web_port}, data on port {srv.data_port}; from another machine: "
            f"ssh -L {srv.web_port}:127.0.0.1:{srv.web_port} -L {srv.data_port}:127.0.0.1:{srv.data_port} <host>)")
        out("press Ctrl-C to stop")
        if open_browser and has_display():
            webbrowser.open(srv.viewer_url)
        try:
            while srv._proc is not None and srv._proc.poll() is None:
                time.sleep(0.5)
        except KeyboardInterrupt:
            out("stopped")
            return 0
    return 1


def view(path: str | os.PathLike, *, web: bool = False, web_port: int = DEFAULT_WEB_PORT,
         data_port: int = DEFAULT_DATA_PORT, open_browser: bool = True,
         out: Callable[[str], None] = print) -> int:
    """``immmot view``: the native viewer if there is a display, else instructions; ``web``: serve it."""
    files = recordings_of(path)
    if web:
        return serve_web(path, web_port=web_port, data_port=data_port, open_browser=open_browser, out=out)
    if not has_display():
        out(open_instructions(path))
        return 0
    return subprocess.call([rerun_binary(), *map(str, files)])
