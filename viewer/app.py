"""Opening recordings: the native viewer, the web viewer on localhost, and live streaming.

* :func:`view` opens a ``.rrd`` in the native Rerun viewer when a display exists and
  otherwise prints how to open it (copy it to a machine with a display, or serve it).
* :class:`WebServer` serves a recording to Rerun's web viewer on 127.0.0.1 only: a small
  HTTP server (in this process) serves the file itself, with the CORS header the web viewer
  needs, and ``rerun --serve-web --bind 127.0.0.1`` (the binary shipped in the rerun-sdk
  wheel, a child process) serves the viewer page, pointed at the file with
  ``?url=http://127.0.0.1:<data port>/<name>.rrd``. Further files (a blueprint ``.rbl``) are
  further ``url=`` parameters; a ``#when=frame@N`` fragment asks for the time cursor at frame
  N. From another machine, forward both ports:
  ``ssh -L 9090:127.0.0.1:9090 -L 9091:127.0.0.1:9091 host``.
* :func:`serve_web` runs a :class:`WebServer` until Ctrl-C, SIGTERM or SIGHUP, and always
  stops the ``rerun`` child and frees both ports on the way out.
* Live: start a viewer first (``rerun``, or ``rerun --serve-web --bind 127.0.0.1`` for a
  browser), then track with ``RerunSink(..., connect="rerun+http://127.0.0.1:9876/proxy")``;
  the viewer shows the frames as they are tracked.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import http.server
import numbers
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
from typing import Callable, Iterator, Sequence

from immmot.errors import InputError
from viewer._common import SERIES_SUFFIX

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


RRD_MAGIC = b"RRF2"
"""How a file written by rerun-sdk 0.41 starts (``.rrd`` recordings and ``.rbl`` blueprints
alike), followed by the writer's version (4 bytes) and encoding options (4 bytes)."""
RRD_HEADER_LEN = 12
OLD_RRD_MAGICS = (b"RRF0", b"RRF1")
"""Older encodings, which Rerun 0.41 recognises and refuses."""


def check_rerun_file(path: str | os.PathLike, suffixes: Sequence[str] = (".rrd",)) -> Path:
    """``path`` if it is a Rerun file (checked by its leading bytes, not only its name), else an
    :class:`InputError` naming it."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such recording")
    if p.suffix not in suffixes:
        raise InputError(f"{p}: not a Rerun recording ({' or '.join(suffixes)})")
    with open(p, "rb") as f:
        head = f.read(RRD_HEADER_LEN)
    if len(head) < RRD_HEADER_LEN or not head.startswith(RRD_MAGIC):
        raise InputError(f"{p}: not a Rerun recording ({_why_not_rerun(head)})")
    return p


def _why_not_rerun(head: bytes) -> str:
    if not head:
        return "empty file"
    if head[:4] in OLD_RRD_MAGICS:
        return f"written by an older Rerun ({head[:4].decode()}), which this version cannot read"
    if len(head) < RRD_HEADER_LEN:
        return f"{len(head)} bytes, shorter than Rerun's {RRD_HEADER_LEN}-byte file header"
    return f"starts with {head[:4]!r}, not {RRD_MAGIC.decode()}"


def recordings_of(path: str | os.PathLike) -> list[Path]:
    """The recordings a path names: a ``.rrd`` file, or every ``.rrd`` of a folder (the
    one-recording-per-scene layout of ``--rrd-per-scene``), sorted by name, without the per-track
    files beside them (``<name>.tracks.rrd``: the inspector loads those); each one checked to
    be a Rerun file."""
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix == ".rrd" and f.is_file()
                       and not f.name.endswith(SERIES_SUFFIX))
        if not files:
            raise InputError(f"{p}: folder holds no recordings (.rrd)")
        return [check_rerun_file(f) for f in files]
    return [check_rerun_file(p)]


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
    """A TCP port free on ``host`` right now (the OS's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class _FileHandler(http.server.BaseHTTPRequestHandler):
    """Serves the given files, each at ``/<its name>``, with the CORS header the web viewer needs;
    counts each file's complete downloads in ``served``."""

    routes: dict[str, Path]
    served: collections.Counter[str]
    lock: threading.Lock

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
        if file is None:
            return
        with open(file, "rb") as f:
            try:
                shutil.copyfileobj(f, self.wfile, 1 << 20)
                self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError):
                return
        with self.lock:
            self.served[file.name] += 1


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent() -> Callable[[], None] | None:
    """On Linux, a ``preexec_fn`` that has the kernel SIGKILL the child when the thread that
    started it ends (its process exiting, even by SIGKILL); elsewhere None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    parent = os.getpid()

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the line above took effect
            os._exit(1)

    return preexec


def _when_fragment(when: tuple[str, int] | None) -> str:
    """``#when=<timeline>@<time>``: the web viewer's time cursor, or "" for none."""
    if when is None:
        return ""
    ok = isinstance(when, (tuple, list)) and len(when) == 2
    timeline, t = when if ok else ("", None)
    if not isinstance(timeline, str) or not timeline or isinstance(t, bool) or not isinstance(t, numbers.Integral):
        raise InputError(f"when={when!r}: expected (timeline name, integer time), e.g. ('frame', 17)")
    return f"#when={urllib.parse.quote(timeline, safe='')}@{int(t)}"


class WebServer:
    """A recording (a ``.rrd``, or a folder of them: one recording each) served to Rerun's web
    viewer on 127.0.0.1 (see the module docstring).

    ``extra_files``: further Rerun files to open with the recordings (e.g. a blueprint
    ``.rbl``), served too and listed after them in the viewer URL. ``when``: where the
    viewer URL asks for the time cursor, e.g. ``("frame", 17)`` appends ``#when=frame@17``
    (Rerun's URL fragment; the 0.41 web viewer was seen to leave the cursor at the first
    frame for recordings opened from an HTTP URL). ``web_port`` / ``data_port``: 0 picks
    free ports. Every file is checked before any server starts.

    Use as a context manager, or call :meth:`start` and :meth:`close`. The ``rerun`` child
    runs in its own session and, on Linux, is killed by the kernel when the thread that
    called :meth:`start` ends: start it from a thread that outlives the server (e.g. the
    main thread).
    """

    def __init__(self, path: str | os.PathLike, *, extra_files: Sequence[str | os.PathLike] = (),
                 when: tuple[str, int] | None = None, web_port: int = DEFAULT_WEB_PORT,
                 data_port: int = DEFAULT_DATA_PORT, host: str = LOCALHOST) -> None:
        self.files = [f.resolve() for f in recordings_of(path)]
        self.file = self.files[0]
        self.extra_files = [check_rerun_file(f, (".rbl", ".rrd")).resolve() for f in extra_files]
        self._fragment = _when_fragment(when)
        self.when = when
        names = [f.name for f in self.files + self.extra_files]
        if len(set(names)) != len(names):
            raise InputError(f"{self.file.parent}: files with the same name cannot be served together ({names})")
        self.host = host
        self.web_port = int(web_port) or free_port(host)
        self._data_port = int(data_port)
        self._httpd: http.server.ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._proc: subprocess.Popen | None = None
        self._log: list[str] = []
        self._served: collections.Counter[str] = collections.Counter()

    @property
    def data_port(self) -> int:
        return self._httpd.server_address[1] if self._httpd else self._data_port

    def _url_of(self, file: Path) -> str:
        return f"http://{self.host}:{self.data_port}/{urllib.parse.quote(file.name)}"

    @property
    def data_urls(self) -> list[str]:
        """The recordings' URLs on the data port."""
        return [self._url_of(f) for f in self.files]

    @property
    def data_url(self) -> str:
        return self.data_urls[0]

    @property
    def extra_urls(self) -> list[str]:
        """The extra files' URLs on the data port."""
        return [self._url_of(f) for f in self.extra_files]

    @property
    def page_url(self) -> str:
        return f"http://{self.host}:{self.web_port}/"

    @property
    def viewer_url(self) -> str:
        """The page with the recordings and extra files: what a user opens in the browser.

        ``renderer=webgl``: the viewer's default renderer, WebGPU, fails in a browser without
        a GPU (Chromium's software WebGPU adapter refuses the viewer's 32 MiB buffers), while
        WebGL runs everywhere, with software rasterisation if need be.
        """
        query = "&".join(f"url={urllib.parse.quote(u, safe='')}" for u in self.data_urls + self.extra_urls)
        return f"{self.page_url}?{query}&renderer=webgl{self._fragment}"

    def served(self) -> dict[str, int]:
        """How many times each file (by name) was downloaded to its end so far."""
        return dict(self._served)

    def start(self, timeout: float = 20.0) -> WebServer:
        """Start both servers; returns once the viewer page answers. Anything that stops the
        start-up (an error, Ctrl-C) closes what was started before it propagates."""
        try:
            self._start_http()
            self._start_rerun()
            self._wait_for_page(timeout)
        except BaseException:
            self.close()
            raise
        return self

    def _start_http(self) -> None:
        routes = {"/" + f.name: f for f in self.files + self.extra_files}
        handler = type("Handler", (_FileHandler,), {"routes": routes, "served": self._served,
                                                     "lock": threading.Lock()})
        try:
            self._httpd = http.server.ThreadingHTTPServer((self.host, self._data_port), handler)
        except OSError as exc:
            raise InputError(f"cannot serve {self.file} on {self.host}:{self._data_port}: {exc}") from None
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="rrd-http", daemon=True)
        self._thread.start()

    def _start_rerun(self) -> None:
        cmd = [rerun_binary(), "--serve-web", "--bind", self.host, "--web-viewer-port", str(self.web_port),
               "--port", str(free_port(self.host)), *self.data_urls, *self.extra_urls]
        env = dict(os.environ)
        env.setdefault("RERUN_ANALYTICS", "0")
        self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env=env, start_new_session=True, preexec_fn=_die_with_parent(),
                                      text=True, errors="replace")
        threading.Thread(target=self._drain, name="rerun-log", daemon=True).start()

    def _wait_for_page(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            if self._proc is None or self._proc.poll() is not None:
                raise InputError(f"the web viewer did not start (port {self.web_port} busy?): {self.last_log()}")
            try:
                with urllib.request.urlopen(self.page_url, timeout=1.0) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise InputError(f"the web viewer did not answer on {self.page_url} within {timeout:.0f} s")
            time.sleep(0.1)

    def _drain(self) -> None:
        proc = self._proc
        if proc is None or proc.stdout is None:
            return
        for line in proc.stdout:
            self._log.append(line.rstrip())
            del self._log[:-50]

    def last_log(self, n: int = 5) -> str:
        """The last lines the ``rerun`` child printed."""
        return " | ".join(self._log[-n:])

    @property
    def pid(self) -> int | None:
        """The ``rerun`` child's process id while it runs."""
        return self._proc.pid if self._proc is not None else None

    def wait(self) -> int:
        """Block until the ``rerun`` child exits; its exit code."""
        if self._proc is None:
            raise RuntimeError("the web server is not started")
        return self._proc.wait()

    def close(self) -> None:
        """Stop the ``rerun`` child (its whole process group) and the HTTP server; both ports
        are free afterwards. Safe to call more than once."""
        proc, self._proc = self._proc, None
        if proc is not None:
            _stop_group(proc)
        httpd, self._httpd = self._httpd, None
        if httpd is not None:
            httpd.shutdown()
            httpd.server_close()

    def __enter__(self) -> WebServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group of ``proc`` (a child started in its own session), SIGKILL
    after 10 s, and reap it."""
    for sig, grace in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=grace)
            return
        except subprocess.TimeoutExpired:
            continue


STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """Inside the block the first SIGINT, SIGTERM or SIGHUP raises KeyboardInterrupt and later
    ones are ignored (so that the clean-up it starts runs to its end); the previous handlers
    come back afterwards. Only in the main thread (elsewhere Python cannot set handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = False

    def handler(signum: int, frame: object) -> None:
        nonlocal fired
        if not fired:
            fired = True
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def _announce(srv: WebServer, out: Callable[[str], None]) -> None:
    what = str(srv.file) if len(srv.files) == 1 else f"{len(srv.files)} recordings of {srv.file.parent}"
    out(f"serving {what} on 127.0.0.1 only: open {srv.viewer_url}")
    out(f"  (page on port {srv.web_port}, data on port {srv.data_port}; from another machine: "
        f"ssh -L {srv.web_port}:127.0.0.1:{srv.web_port} -L {srv.data_port}:127.0.0.1:{srv.data_port} <host>)")
    out("press Ctrl-C to stop")


def serve_web(path: str | os.PathLike, *, extra_files: Sequence[str | os.PathLike] = (),
              when: tuple[str, int] | None = None, web_port: int = DEFAULT_WEB_PORT,
              data_port: int = DEFAULT_DATA_PORT, open_browser: bool = True,
              out: Callable[[str], None] = print) -> int:
    """Serve ``path`` (and ``extra_files``, see :class:`WebServer`) to the web viewer on
    localhost until Ctrl-C, SIGTERM or SIGHUP (exit code 0, after a "stopped" line; the
    ``rerun`` child is stopped and both ports freed) or until the ``rerun`` child exits on
    its own (exit code 1). Bad files raise :class:`InputError` before anything starts."""
    srv = WebServer(path, extra_files=extra_files, when=when, web_port=web_port, data_port=data_port)
    with _stop_on_signals():
        try:
            with srv:
                _announce(srv, out)
                sys.stdout.flush()  # the URL must reach a pipe now, not when the buffer fills
                if open_browser and has_display():
                    webbrowser.open(srv.viewer_url)
                code = srv.wait()
                out(f"the web viewer exited by itself (code {code}): {srv.last_log()}")
                return 1
        except KeyboardInterrupt:
            srv.close()  # again: a no-op unless the signal came in the middle of the first close
            out("stopped")
            return 0


def view(path: str | os.PathLike, *, web: bool = False, extra_files: Sequence[str | os.PathLike] = (),
         when: tuple[str, int] | None = None, web_port: int = DEFAULT_WEB_PORT,
         data_port: int = DEFAULT_DATA_PORT, open_browser: bool = True,
         out: Callable[[str], None] = print) -> int:
    """``immmot view``: the native viewer if there is a display (``when`` applies to the web
    viewer only), else instructions; ``web``: serve it (:func:`serve_web`)."""
    files = recordings_of(path)
    extras = [check_rerun_file(f, (".rbl", ".rrd")) for f in extra_files]
    if web:
        return serve_web(path, extra_files=extras, when=when, web_port=web_port, data_port=data_port,
                         open_browser=open_browser, out=out)
    if not has_display():
        out(open_instructions(path))
        return 0
    return subprocess.call([rerun_binary(), *map(str, files), *map(str, extras)])
