"""The web viewer route: ``immmot view REC --web`` opened in headless Chromium, and its
shutdown on SIGTERM / SIGHUP / SIGKILL; which files it refuses; what its URL carries.

One short scene (4 s, 8 key frames) is tracked once per module into two recordings: the
full one and one without the LiDAR points.
The browser tests (marker ``browser``) skip without Chromium or Playwright, unless
``IMMMOT_REQUIRE_BROWSER=1`` (CI), where they fail instead.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import socket
import subprocess
import time
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import psutil
import pytest

os.environ["CI"] = "1"  # Rerun analytics off, before rerun is imported
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import rerun.blueprint as rrb  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

import viewer.app as app  # noqa: E402
from browser import crop, frame_numbers, has_content, open_page, require_browser, saturated_fraction, start_cli  # noqa: E402,E501
from immmot.config.tree import load_tracker_config  # noqa: E402
from immmot.errors import InputError  # noqa: E402
from immmot.run import run_tracker  # noqa: E402
from viewer.app import WebServer  # noqa: E402
from viewer.logger import RerunSink  # noqa: E402

from conftest import TRACKER_CFG, free_port  # noqa: E402

# Console warnings of the page that are not the recording's nor ours, and why each is benign.
# Console errors and page errors: none is tolerated.
TOLERATED_WARNINGS = {
    "using deprecated parameters for the initialization function":
        "rerun's own index.html calls wasm-bindgen's loader the old way",
    'found 0 values for "notebook" query':
        "rerun's index.html warns about each optional query parameter left out",
    'found 0 values for "persist" query':
        "the same, for the persist parameter",
    "Software rasterizer detected":
        "no GPU here: WebGL runs on SwiftShader (said twice: egui_wgpu and re_renderer)",
    "Unhandled egui viewport command":
        "egui asks for window decorations, transparency and user attention, which a browser tab lacks",
    "Failed to load examples: manifest is invalid":
        "the welcome screen's example list comes from the internet, answered offline with an empty body",
    'Timeline "frame" not found':
        "the blueprint's time panel names the frame timeline, and when it is applied before the first"
        " frame's data has arrived (the recording starts with static data) the viewer says so once;"
        " the tests check that the whole frame timeline is there once loaded",
}

# Screen regions (fractions of the 1600x1000 viewport) of the default layout: the 3D view on
# the left of the centre, the time-series panels to its right.
REGION_3D = (0.14, 0.07, 0.52, 0.55)
REGION_PLOTS = (0.55, 0.07, 0.80, 0.72)

@pytest.fixture(scope="module")
def recordings(synth_worlds, tmp_path_factory) -> tuple[Path, Path]:
    """One 4-second scene tracked once into two recordings: the full one (points and ghosts),
    as `immmot track --rrd` writes it, and one without the LiDAR points (lighter to draw)."""
    root = tmp_path_factory.mktemp("web_viewer")
    frames = synth_worlds.get("world.n_scenes=1", "world.scene_duration_s=4").frames
    full, light = root / "run.rrd", root / "light" / "run.rrd"
    run_tracker(frames, load_tracker_config(TRACKER_CFG), [RerunSink(full), RerunSink(light, points=False)])
    return full, light


@pytest.fixture(scope="module")
def recording(recordings) -> Path:
    return recordings[0]


# ----------------------------------------------------------------------------- `immmot view --web` as a process


@dataclass
class ViewProcess:
    proc: subprocess.Popen
    lines: "queue.Queue[str | None]"
    stdout: list[str] = field(default_factory=list)

    def read_until(self, pattern: str, timeout_s: float = 60.0) -> re.Match | None:
        """Collect stdout lines until one matches; None if the output ends first."""
        while True:
            try:
                line = self.lines.get(timeout=timeout_s)
            except queue.Empty:
                raise AssertionError(f"no line matching {pattern!r} within {timeout_s:.0f} s: {self.stdout}") from None
            if line is None:
                return None
            self.stdout.append(line)
            m = re.search(pattern, line)
            if m:
                return m

    def finish(self, timeout_s: float = 60.0) -> tuple[int, str, str]:
        """Wait for the exit; (exit code, all stdout, all stderr)."""
        code = self.proc.wait(timeout=timeout_s)
        while (line := self.lines.get(timeout=10)) is not None:
            self.stdout.append(line)
        return code, "\n".join(self.stdout), self.proc.stderr.read() if self.proc.stderr else ""

    def rerun_children(self) -> list[psutil.Process]:
        """The `rerun` processes this one started."""
        try:
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []
        return [k for k in kids if _is_rerun(k)]


def _is_rerun(p: psutil.Process) -> bool:
    try:
        return Path(p.exe()).name == "rerun" or any(Path(a).name == "rerun" for a in p.cmdline()[:1])
    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
        return False


def start_view(*args: str) -> ViewProcess:
    """``immmot view <args>`` in a child process, its stdout read line by line."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYTHONUNBUFFERED")}
    return ViewProcess(*start_cli("view", *args, env=env))


@pytest.fixture
def processes():
    """Every `immmot view` started by a test is killed at its end if it still runs."""
    started: list[ViewProcess] = []
    yield started
    for vp in started:
        if vp.proc.poll() is None:
            vp.proc.kill()
            vp.proc.wait(timeout=30)


URL_LINE = r"open (http://127\.0\.0\.1:\d+/\?\S+)"
PORTS_LINE = r"page on port (\d+), data on port (\d+)"


def serve(processes: list[ViewProcess], rec: Path, *extra: str) -> tuple[ViewProcess, str, tuple[int, int]]:
    """`immmot view REC --web --no-browser` on free ports (the page's from conftest's :func:`free_port`,
    the data port 0: the OS's pick): the process, its URL, its two ports."""
    web_port = free_port()
    vp = start_view(str(rec), "--web", "--web-port", str(web_port), "--data-port", "0", "--no-browser", *extra)
    processes.append(vp)
    url = vp.read_until(URL_LINE)
    assert url is not None, vp.finish()
    ports = vp.read_until(PORTS_LINE)
    assert ports is not None, vp.finish()
    assert int(ports.group(1)) == web_port, ports.group(0)
    return vp, url.group(1), (int(ports.group(1)), int(ports.group(2)))


def port_free(port: int) -> bool:
    """Whether a server could listen on 127.0.0.1:port now (with SO_REUSEADDR, as both of the
    route's servers and any next one bind: connections left in TIME_WAIT do not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
    return True


def gone(procs: list[psutil.Process], wait_s: float = 15.0) -> bool:
    """Whether all of ``procs`` have ended (a zombie waiting for its new parent counts as ended)."""
    _, alive = psutil.wait_procs(procs, timeout=wait_s)
    return all(p.status() == psutil.STATUS_ZOMBIE for p in alive if p.is_running())


def assert_stopped_cleanly(vp: ViewProcess, sig: int, ports: tuple[int, int], rerun: list[psutil.Process]) -> None:
    vp.proc.send_signal(sig)
    code, out, err = vp.finish()
    assert code == 0, (out, err)
    assert out.splitlines()[-1] == "stopped", out
    assert "error" not in err.lower() and "Traceback" not in err, err
    assert gone(rerun), [p.pid for p in rerun]
    assert port_free(ports[0]) and port_free(ports[1]), ports


# ----------------------------------------------------------------------------- in the browser


def unexpected_console(page) -> list[str]:
    """Console errors, page errors and warnings that are not in TOLERATED_WARNINGS."""
    bad = [f"error: {m.text}" for m in page.messages("error")]
    bad += [f"page error: {e}" for e in page.page_errors]
    bad += [f"warning: {m.text}" for m in page.messages("warning")
            if not any(t in m.text for t in TOLERATED_WARNINGS)]
    return bad


def loaded(frames: list[int]):
    """Whether the viewer has every source in and the recording's whole frame timeline."""
    want = (frames[0], frames[-1])
    return lambda st: not st.loading and any(r.timelines.get("frame") == want for r in st.recordings)


@pytest.mark.browser
def test_web_viewer_shows_the_recording_in_chromium_then_stops_on_sigterm(recording, processes, tmp_path):
    require_browser()
    frames = frame_numbers(recording)
    vp, url, ports = serve(processes, recording)
    rerun = vp.rerun_children()
    assert len(rerun) == 1, rerun
    with open_page(url) as page:
        page.wait_for_canvas()
        st = page.wait_until(loaded(frames))
        shot = page.screenshot(tmp_path / "viewer.png")
        assert page.crashed() is None
        assert st.viewer_version.startswith("0.41"), st.viewer_version
        assert [r.store_id.split(":")[:2] for r in st.recordings] == [["Recording", "immmot"]]
        classes = {v.view_class for v in st.views}
        assert {"3D", "TimeSeries"} <= classes, st.views
        assert [(v.name, v.reports) for v in st.views if v.reports] == []
        assert has_content(shot), "blank page"
        world, plots = crop(shot, *REGION_3D), crop(shot, *REGION_PLOTS)
        assert has_content(world) and saturated_fraction(world) > 0.005, "the 3D view shows no coloured boxes"
        assert has_content(plots) and saturated_fraction(plots) > 0.002, "the plots show no coloured lines"
        assert unexpected_console(page) == []
    assert_stopped_cleanly(vp, signal.SIGTERM, ports, rerun)


@pytest.mark.browser
def test_blueprint_file_served_beside_the_recording_sets_the_layout(recordings, tmp_path):
    require_browser()
    recording = recordings[1]
    frames = frame_numbers(recording)
    app_id = RrdReader(recording).recordings()[0].application_id
    blueprint = tmp_path / "only_world.rbl"
    rrb.Blueprint(rrb.Spatial3DView(origin="/world", name="only the world"),
                  rrb.TimePanel(timeline="frame", play_state="paused")).save(app_id, str(blueprint))
    with WebServer(recording, extra_files=[blueprint], when=("frame", 3), web_port=0, data_port=0) as srv:
        with open_page(srv.viewer_url) as page:
            page.wait_for_canvas()
            st = page.wait_until(loaded(frames))
            assert [(v.view_class, v.name) for v in st.views] == [("3D", "only the world")]
            assert srv.served() == {recording.name: 1, blueprint.name: 1}
            assert unexpected_console(page) == []
            cursor = st.recordings[0].cursor
    if cursor != ("frame", 3):
        pytest.xfail(f"rerun 0.41's web viewer leaves the cursor at {cursor} despite #when=frame@3")


# ----------------------------------------------------------------------------- signals, without a browser


def test_sighup_stops_the_web_viewer_and_frees_both_ports(recording, processes):
    vp, url, ports = serve(processes, recording)
    assert "&renderer=webgl" in url
    assert urllib.request.urlopen(url, timeout=10).status == 200
    rerun = vp.rerun_children()
    assert len(rerun) == 1 and not port_free(ports[0]) and not port_free(ports[1])
    assert_stopped_cleanly(vp, signal.SIGHUP, ports, rerun)


def start_up(processes: list[ViewProcess], rec: Path) -> tuple[ViewProcess, tuple[int, int], list[psutil.Process]]:
    """`immmot view REC --web` on given free ports, returned as soon as its rerun child runs
    (start-up under way: the page may not answer yet, the URL may not be printed yet)."""
    ports = (free_port(), free_port())
    vp = start_view(str(rec), "--web", "--web-port", str(ports[0]), "--data-port", str(ports[1]), "--no-browser")
    processes.append(vp)
    rerun: list[psutil.Process] = []
    while not rerun and vp.proc.poll() is None:
        rerun = vp.rerun_children()
        time.sleep(0.01)
    assert rerun, vp.finish()
    return vp, ports, rerun


def test_sigterm_in_the_middle_of_start_up_leaves_nothing_behind(recording, processes):
    vp, ports, rerun = start_up(processes, recording)
    assert_stopped_cleanly(vp, signal.SIGTERM, ports, rerun)


def test_sigkill_in_the_middle_of_start_up_takes_the_rerun_child_along(recording, processes):
    vp, ports, rerun = start_up(processes, recording)
    vp.proc.kill()
    vp.proc.wait(timeout=30)
    assert gone(rerun), "the rerun child outlived its killed parent"
    assert port_free(ports[0]) and port_free(ports[1])


# ----------------------------------------------------------------------------- what it serves, what it refuses


def _rerun_file(tmp_path: Path, name: str, app_id: str) -> Path:
    path = tmp_path / name
    rrb.Blueprint(rrb.Spatial3DView(origin="/world")).save(app_id, str(path))
    return path


def test_viewer_url_lists_recordings_then_extra_files_then_the_renderer_and_time(recording, tmp_path):
    extra = _rerun_file(tmp_path, "layout.rbl", "immmot")
    srv = WebServer(recording, extra_files=[extra], when=("frame", 17), web_port=4321, data_port=4322)
    parts = urllib.parse.urlsplit(srv.viewer_url)
    query = urllib.parse.parse_qs(parts.query)
    assert parts.netloc == "127.0.0.1:4321" and parts.fragment == "when=frame@17"
    assert query["url"] == [f"http://127.0.0.1:4322/{recording.name}", "http://127.0.0.1:4322/layout.rbl"]
    assert query["renderer"] == ["webgl"]
    assert urllib.parse.urlsplit(WebServer(recording).viewer_url).fragment == ""
    for bad in (("frame",), ("frame", 1.5), ("", 3), ("frame", True)):
        with pytest.raises(InputError, match="when="):
            WebServer(recording, when=bad)


def test_extra_files_are_served_beside_the_recording(recording, tmp_path):
    extra = _rerun_file(tmp_path, "layout.rbl", "immmot")
    with WebServer(recording, extra_files=[extra], web_port=0, data_port=0) as srv:
        with urllib.request.urlopen(srv.extra_urls[0], timeout=10) as r:
            assert r.read() == extra.read_bytes()
        deadline = time.monotonic() + 10  # the server counts a download once it has sent the last byte
        while not srv.served() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert srv.served() == {"layout.rbl": 1}
    with pytest.raises(InputError, match="same name"):
        WebServer(recording, extra_files=[recording])


@pytest.fixture
def no_servers(monkeypatch):
    """Fails the test if the route starts either server."""
    def refuse(*args, **kwargs):
        raise AssertionError("a server was started")

    monkeypatch.setattr(app.subprocess, "Popen", refuse)
    monkeypatch.setattr(app.http.server, "ThreadingHTTPServer", refuse)


@pytest.mark.parametrize("content", [b"", b"RRF2\x00\x29\x00", b"hello, not a recording\n", b"RRF1" + bytes(20)],
                         ids=["empty", "7 bytes", "text", "old header"])
def test_a_file_named_rrd_that_is_not_a_recording_is_refused_before_any_server(tmp_path, no_servers, content):
    bad = tmp_path / "fake.rrd"
    bad.write_bytes(content)
    with pytest.raises(InputError, match=re.escape(str(bad)) + ": not a Rerun recording"):
        app.serve_web(bad, web_port=0, data_port=0, open_browser=False, out=lambda line: None)


def test_every_recording_of_a_folder_and_every_extra_file_is_checked(recording, tmp_path, no_servers):
    folder = tmp_path / "scenes"
    folder.mkdir()
    (folder / "a.rrd").write_bytes(recording.read_bytes())
    (folder / "b.rrd").write_bytes(b"not a recording")
    with pytest.raises(InputError, match="b.rrd: not a Rerun recording"):
        app.serve_web(folder, open_browser=False, out=lambda line: None)
    (folder / "b.rrd").unlink()
    bad_extra = tmp_path / "bad.rbl"
    bad_extra.write_bytes(b"{}")
    with pytest.raises(InputError, match="bad.rbl: not a Rerun recording"):
        app.serve_web(folder, extra_files=[bad_extra], open_browser=False, out=lambda line: None)
    assert [p.name for p in app.recordings_of(folder)] == ["a.rrd"]
    assert app.check_rerun_file(_rerun_file(tmp_path, "ok.rbl", "immmot"), (".rbl",)).name == "ok.rbl"


def test_cli_refuses_a_non_recording_with_exit_code_2_and_one_error_line(tmp_path, processes):
    bad = tmp_path / "notes.rrd"
    bad.write_text("a text file with the wrong name\n")
    vp = start_view(str(bad), "--web", "--web-port", "0", "--data-port", "0", "--no-browser")
    processes.append(vp)
    code, out, err = vp.finish()
    assert code == 2, (out, err)
    assert "serving" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(bad) in lines[0], err
