"""The pages in a real browser: headless Chromium (Debian's package) driven by Playwright,
against a real ``rodforce serve`` started here on a free port.

Every page is loaded with every request that does not go to the server's own
``127.0.0.1`` address aborted and recorded, and with the console watched: a page passes
only with no console error, no uncaught exception and no request off the host. The
viewer is then driven like a user would: each built-in example, a sequence played, the
live replay through ``/v1/stream`` (also on a server with an API key, which the page
sends as the WebSocket subprotocol ``key.<key>``), a file picked and a file dropped, a
bad file. A page of another origin (a second server here) cannot open the stream.
Screenshots go to ``tests/artifacts/browser/`` (ignored by git).
"""

from __future__ import annotations

import contextlib
import copy
import http.server
import json
import os
import shutil
import sys
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests.helpers import REPO, live_server

pytestmark = pytest.mark.slow  # a live server and a browser

ARTIFACTS = REPO / "tests" / "artifacts" / "browser"
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium"
                                         if Path("/usr/bin/chromium").exists() else None)
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-default-apps", "--disable-extensions"]
EXAMPLES = ["frame_known", "frame_unknown", "frame_slicer", "sequence"]
TIMEOUT_MS = 30_000

if CHROMIUM is None:
    pytest.skip("Chromium is not installed (Debian: apt-get install chromium; .ci/run does "
                "it): the browser tests need it", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api",
                               reason="Playwright for Python is not installed (dev extra)")


# -- the server -----------------------------------------------------------------------------
def _get(url: str, timeout: float = 5.0) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _post(url: str, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[SimpleNamespace]:
    """``rodforce serve`` on a free port of 127.0.0.1, once it is ready (no API key)."""
    logs = tmp_path_factory.mktemp("browser-server")
    env = {**os.environ, "RODFORCE_WORKERS": "2", "RODFORCE_LOG_LEVEL": "warning",
           "PYTHONDONTWRITEBYTECODE": "1", "MPLCONFIGDIR": str(logs / "mpl")}
    env.pop("RODFORCE_API_KEY", None)
    with live_server(_serve_argv, env, logs, logs) as srv:
        yield SimpleNamespace(base=srv.base, port=srv.port, logs=logs)


def _serve_argv(port: int) -> list[str]:
    return [str(Path(sys.executable).parent / "rodforce"), "serve", "--host", "127.0.0.1",
            "--port", str(port)]


# -- the browser ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser() -> Iterator:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


class Watched:
    """A page whose console errors, uncaught exceptions and off-host requests are kept."""

    def __init__(self, page, base: str) -> None:
        self.page = page
        self.base = base
        self.errors: list[str] = []
        self.off_host: list[str] = []
        self.requested: list[str] = []
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.errors.append(f"uncaught: {exc}"))
        page.route("**/*", self._route)

    def _console(self, msg) -> None:
        if msg.type == "error":
            self.errors.append(f"console: {msg.text}")

    def _route(self, route) -> None:
        url = route.request.url
        if url.startswith(self.base + "/"):
            self.requested.append(url[len(self.base):])
            route.continue_()
        elif url.startswith(("data:", "blob:", "about:")):
            route.continue_()
        else:
            self.off_host.append(url)
            route.abort()

    def goto(self, path: str) -> None:
        self.page.goto(self.base + path, wait_until="load")

    def shot(self, name: str, full_page: bool = True) -> Path:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        self.page.screenshot(path=str(path), full_page=full_page)
        return path

    def expect_http_error(self, status: int) -> None:
        """Forget the console's report of a ``status`` reply the test caused on purpose
        (Chromium logs every failed resource, including an API's 4xx)."""
        self.errors = [e for e in self.errors if f"status of {status}" not in e]

    def check(self) -> None:
        assert self.off_host == [], "requests that left the host"
        assert self.errors == []


@pytest.fixture(scope="module")
def context(browser) -> Iterator:
    """One browser context for the module: its HTTP and code caches spare each test the
    4.8 MB of Plotly (each test still gets its own page, with its own sessionStorage)."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 900},
                              service_workers="block")
    try:
        yield ctx
    finally:
        ctx.close()


@pytest.fixture
def watched(context, server) -> Iterator[Watched]:
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    w = Watched(page, server.base)
    try:
        yield w
        w.check()
    finally:
        page.close()


def open_viewer(w: Watched, example: str | None = None) -> None:
    w.goto("/viewer" + (f"?example={example}" if example else ""))
    w.page.wait_for_selector("body[data-ready=true]")


def forces_shown(w: Watched) -> list[str]:
    return w.page.locator("#forces-table tbody td.magnitude").all_inner_texts()


# -- every page renders offline -------------------------------------------------------------
def test_landing_page(watched):
    watched.goto("/")
    watched.page.wait_for_selector("h1")
    links = watched.page.eval_on_selector_all("a", "els => els.map(e => e.getAttribute('href'))")
    assert {"viewer", "docs", "redoc", "healthz", "readyz", "metrics"} <= set(links)
    watched.shot("home")


def test_swagger_ui_renders_from_the_package(watched):
    watched.goto("/docs")
    watched.page.wait_for_selector(".swagger-ui .info .title")
    assert "rodforce" in watched.page.inner_text(".swagger-ui .info .title")
    watched.page.wait_for_selector(".opblock-summary-path[data-path='/v1/estimate/sequence']")
    assert "/static/vendor/swagger-ui/swagger-ui-bundle.js" in watched.requested
    watched.shot("docs", full_page=False)


def test_redoc_renders_from_the_package_with_its_fonts(watched):
    watched.goto("/redoc")
    watched.page.wait_for_selector("h1:has-text('rodforce')")
    watched.page.wait_for_selector("h2:has-text('Contact forces of one frame')")
    watched.page.evaluate("document.fonts.ready")
    assert "/static/vendor/fonts/fonts.css" in watched.requested
    assert any(r.endswith(".woff2") for r in watched.requested)
    family = watched.page.evaluate("getComputedStyle(document.querySelector('h1')).fontFamily")
    assert "Montserrat" in family  # ReDoc's look: its heading font, from the package
    assert watched.page.evaluate("document.fonts.check('700 16px Montserrat')")
    watched.shot("redoc", full_page=False)


def test_viewer_without_an_example_lists_the_examples(watched):
    open_viewer(watched)
    buttons = watched.page.locator("#example-buttons button")
    assert buttons.count() == 4
    assert watched.page.locator("#result").is_hidden()
    assert watched.page.get_attribute("body", "data-key-required") == "false"
    watched.shot("viewer-empty", full_page=False)


# -- the examples ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", EXAMPLES)
def test_example_draws_one_arrow_per_force_with_the_replys_magnitudes(watched, server, name):
    status, raw = _get(f"{server.base}/v1/examples/{name}")
    assert status == 200
    request = json.loads(raw)
    route = "/v1/estimate/sequence" if name == "sequence" else "/v1/estimate"
    status, reply = _post(server.base + route, request)
    assert status == 200
    first = reply["frames"][0] if name == "sequence" else reply
    expected = [f"{f['magnitude_mN']:.1f}" for f in first["forces"]]

    open_viewer(watched, name)
    plot = watched.page.locator(f"#shape-plot[data-example={name}]")
    plot.wait_for()
    assert plot.get_attribute("data-arrows") == str(len(expected))
    assert watched.page.locator("#forces-table tbody tr").count() == len(expected)
    assert forces_shown(watched) == expected  # mN, one decimal, as the API answered
    # the arrows Plotly actually drew: annotations with an arrow (2D) or cones (3D)
    drawn = watched.page.evaluate("""() => {
        const el = document.getElementById('shape-plot');
        const cones = el.data.filter(d => d.type === 'cone').length;
        const arrows = (el.layout.annotations || []).filter(a => a.showarrow).length;
        const scene = el.layout.scene;
        return {cones, arrows, x: scene ? scene.xaxis.title.text : el.layout.xaxis.title.text,
                fitted: el.data.some(d => d.name === 'fitted shape (model)')};
    }""")
    assert drawn["arrows"] + drawn["cones"] == len(expected)
    assert drawn["fitted"] == ("shape_mm" in first["fit"])
    if name == "frame_slicer":
        assert drawn["cones"] == 2 and drawn["x"].startswith("L")  # LPS axes
    else:
        assert drawn["arrows"] == len(expected) and drawn["x"] == "x (mm)"
    summary = watched.page.inner_text("#summary")
    assert all(f"{m} mN" in summary for m in expected)
    assert watched.page.locator("#error").is_hidden()
    watched.shot(f"viewer-{name}")


def test_sequence_plays_through_its_frames(watched, server):
    open_viewer(watched, "sequence")
    watched.page.locator("#shape-plot[data-example=sequence]").wait_for()
    label = watched.page.locator("#frame-label")
    assert label.get_attribute("data-index") == "0"
    assert label.inner_text().startswith("frame 1 of 12")
    assert watched.page.get_attribute("#time-plot", "data-tracks") == "2"
    watched.page.click("#play")
    watched.page.wait_for_function(
        "document.getElementById('frame-label').dataset.index === '11'", timeout=15_000)
    assert label.inner_text().startswith("frame 12 of 12")
    assert watched.page.inner_text("#play").endswith("Play")  # stopped at the last frame
    # the last frame has both contacts, by track
    tracks = watched.page.eval_on_selector_all("#forces-table tbody tr",
                                               "rows => rows.map(r => r.dataset.track)")
    assert sorted(tracks) == ["1", "2"]
    # the slider shows any frame
    watched.page.fill("#frame-slider", "4")
    assert label.get_attribute("data-index") == "4"
    watched.shot("viewer-sequence-played")


def test_live_replay_receives_frames_from_the_stream(watched):
    open_viewer(watched, "sequence")
    watched.page.locator("#shape-plot[data-example=sequence]").wait_for()
    watched.page.click("#live")
    watched.page.wait_for_function(
        "Number(document.getElementById('live-status').dataset.frames) > 0")
    watched.page.wait_for_function(
        "document.getElementById('live-status').dataset.done === 'true'")
    status = watched.page.inner_text("#live-status")
    assert status.startswith("live replay done: 12 frames sent")
    received = int(watched.page.get_attribute("#live-status", "data-frames"))
    assert 0 < received <= 12
    assert watched.page.locator("#error").is_hidden()
    assert int(watched.page.get_attribute("#time-plot", "data-tracks")) >= 1
    watched.shot("viewer-live")


# -- files: picked, dropped, bad ------------------------------------------------------------
def test_a_bad_file_gets_the_api_error_as_the_api_words_it(watched, server, tmp_path):
    status, raw = _get(f"{server.base}/v1/examples/frame_known")
    bad = json.loads(raw)
    del bad["instrument"]  # EI is required
    bad["centerline"]["points"][3][1] = "oops"
    status, reply = _post(server.base + "/v1/estimate", bad)
    assert status == 422 and len(reply["errors"]) == 2
    path = tmp_path / "bad_frame.json"
    path.write_text(json.dumps(bad))

    open_viewer(watched)
    watched.page.set_input_files("#file-input", str(path))
    watched.page.wait_for_selector("#error:not([hidden])")
    assert watched.page.inner_text("#error-message") == reply["message"]
    fields = watched.page.locator("#error-fields li").all_inner_texts()
    assert fields == [f"{e['field']}: {e['message']}" for e in reply["errors"]]
    assert watched.page.get_attribute("#error", "data-source") == "api"
    watched.expect_http_error(422)
    watched.shot("viewer-api-error", full_page=False)

    # not JSON at all: the viewer says so itself
    path.write_text("{not json")
    watched.page.set_input_files("#file-input", str(path))
    watched.page.wait_for_function(
        "document.getElementById('error').dataset.source === 'viewer'")
    assert watched.page.inner_text("#error-message").startswith("bad_frame.json is not a JSON")


def _drop(page, name: str, text: str) -> None:
    """Drop a file on the page as a user dragging it from the desktop would."""
    page.evaluate("""([name, text]) => {
        const dt = new DataTransfer();
        dt.items.add(new File([text], name, {type: 'application/json'}));
        document.dispatchEvent(new DragEvent('dragover', {dataTransfer: dt, bubbles: true,
                                                          cancelable: true}));
        document.dispatchEvent(new DragEvent('drop', {dataTransfer: dt, bubbles: true,
                                                      cancelable: true}));
    }""", [name, text])


def test_a_dropped_slicer_file_is_drawn_in_lps(watched, server):
    status, raw = _get(f"{server.base}/v1/examples/frame_slicer")
    request = json.loads(raw)
    markups = request["centerline"]["slicer_markups"]  # a bare .mrk.json document
    open_viewer(watched)

    # without the stiffness the API refuses it, in its words
    _drop(watched.page, "guidewire.mrk.json", json.dumps(markups))
    watched.page.wait_for_selector("#error:not([hidden])")
    _, reply = _post(server.base + "/v1/estimate", {"centerline": {"slicer_markups": markups}})
    assert watched.page.inner_text("#error-message") == reply["message"]
    watched.expect_http_error(422)

    # with it (Settings), the curve is estimated and drawn with LPS axes
    watched.page.click("#settings summary")
    ei = request["instrument"]["bending_stiffness_Nmm2"][0][1]
    watched.page.fill("#slicer-ei", str(ei))
    _drop(watched.page, "guidewire.mrk.json", json.dumps(markups))
    watched.page.locator("#shape-plot[data-arrows='2']").wait_for()
    assert watched.page.inner_text("#title") == "guidewire.mrk.json"
    assert watched.page.locator("#error").is_hidden()
    names = watched.page.evaluate(
        "() => { const s = document.getElementById('shape-plot').layout.scene;"
        " return [s.xaxis.title.text, s.yaxis.title.text, s.zaxis.title.text]; }")
    assert [n[0] for n in names] == ["L", "P", "S"]
    expected = {"centerline": {"slicer_markups": markups},
                "instrument": {"bending_stiffness_Nmm2": ei}}
    _, direct = _post(server.base + "/v1/estimate", expected)
    assert forces_shown(watched) == [f"{f['magnitude_mN']:.1f}" for f in direct["forces"]]
    watched.shot("viewer-dropped-slicer")


def test_a_picked_sequence_file_is_solved_as_a_sequence(watched, server, tmp_path):
    _, raw = _get(f"{server.base}/v1/examples/sequence")
    request = json.loads(raw)
    short = copy.deepcopy(request)
    short["frames"] = short["frames"][:4]
    for f in short["frames"]:
        f.pop("t_s")  # no times: the frame index is the time axis
    path = tmp_path / "four_frames.json"
    path.write_text(json.dumps(short))
    open_viewer(watched)
    watched.page.set_input_files("#file-input", str(path))
    watched.page.locator("#shape-plot[data-kind=sequence]").wait_for()
    assert watched.page.inner_text("#frame-label") == "frame 1 of 4"
    assert watched.page.evaluate(
        "document.getElementById('time-plot').layout.xaxis.title.text") == "frame index"


# -- the viewer's logic, in the browser ------------------------------------------------------
def test_viewer_logic_in_the_browser(watched):
    """The pure functions of logic.js as the page runs them (node runs more of them in
    test_pages.py when it is installed)."""
    from rodforce.app.plot import ARROW_FRACTION, OKABE_ITO

    open_viewer(watched)
    got = watched.page.evaluate("""() => {
        const L = window.rodforceViewer.logic;
        const a = L.arrows([{position_mm: [0, 0], force_mN: [0, -50]},
                            {position_mm: [10, 0], force_mN: [3, 4]}], 100);
        return {colors: [1, 2, 3, 4, 5, 6, 7, 8, 9, null].map(L.trackColor),
                fmt: [L.fmt(70.849), L.fmt(-0.04), L.fmt(undefined)],
                lengths: a.map(x => x.length), tail: a[0].tail,
                delays: L.frameDelays([{t_s: 0}, {t_s: 0.1}, {t_s: 0.3}])};
    }""")
    assert got["colors"][:9] == [*OKABE_ITO, OKABE_ITO[0]] and got["colors"][9] == "#808080"
    assert got["fmt"] == ["70.8", "0.0", "–"]
    assert got["lengths"][0] == pytest.approx(ARROW_FRACTION * 100)
    assert got["tail"] == pytest.approx([0, ARROW_FRACTION * 100])
    assert got["delays"] == pytest.approx([100, 200])


# -- a service with an API key --------------------------------------------------------------
KEY = "browser-test-key"


@pytest.fixture(scope="module")
def keyed_server(tmp_path_factory) -> Iterator[SimpleNamespace]:
    """A second server, with ``RODFORCE_API_KEY`` set."""
    logs = tmp_path_factory.mktemp("browser-keyed")
    env = {**os.environ, "RODFORCE_WORKERS": "1", "RODFORCE_LOG_LEVEL": "warning",
           "RODFORCE_API_KEY": KEY, "MPLCONFIGDIR": str(logs / "mpl")}
    with live_server(_serve_argv, env, logs, logs) as srv:
        yield SimpleNamespace(base=srv.base, port=srv.port)


def test_viewer_asks_for_the_key_and_uses_it(browser, keyed_server):
    """The key field: the viewer finds out that the server wants a key, sends it on every
    API call once entered, and the live replay with it (the browser offers the WebSocket
    subprotocols ``rodforce`` and ``key.<key>``; the server selects ``rodforce``)."""
    base = keyed_server.base
    assert _get(base + "/viewer")[0] == 200  # the page and its assets are open
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    w = Watched(page, base)
    try:
        w.goto("/viewer?example=frame_known")
        page.wait_for_selector("body[data-ready=true]")
        assert page.get_attribute("body", "data-key-required") == "true"
        assert page.locator("#key-note").is_visible()
        # the 401 of the probe is an expected console error of this page
        w.errors = [e for e in w.errors if "status of 401" not in e]
        assert page.locator("#error").is_hidden()  # it asks for the key rather than fail
        assert "requires an API key" in page.inner_text("#status")
        page.fill("#api-key", KEY)
        page.dispatch_event("#api-key", "change")
        # the example of the URL opens once the key is there
        page.locator("#shape-plot[data-example=frame_known]").wait_for()
        assert page.locator("#example-buttons button").count() == 4
        page.click("#example-buttons button[data-example=sequence]")
        page.locator("#shape-plot[data-example=sequence]").wait_for()
        assert page.locator("#error").is_hidden()
        with page.expect_websocket() as opened:
            page.click("#live")
        assert opened.value.url.endswith("/v1/stream")
        page.wait_for_function(
            "document.getElementById('live-status').dataset.done === 'true'")
        assert page.inner_text("#live-status").startswith("live replay done: 12 frames sent")
        assert int(page.get_attribute("#live-status", "data-frames")) > 0
        assert page.locator("#error").is_hidden()
        assert int(page.get_attribute("#time-plot", "data-tracks")) >= 1
        w.shot("viewer-api-key-live", full_page=False)
        w.check()
    finally:
        context.close()


# -- a page of another origin ---------------------------------------------------------------
OPEN_STREAM = """(async ([url, protocols]) => {
    const ws = new WebSocket(url, protocols);
    return await new Promise((resolve) => {
        ws.onopen = () => { resolve({opened: true, protocol: ws.protocol}); ws.close(1000); };
        ws.onclose = (e) => resolve({opened: false, code: e.code});
    });
})"""


@contextlib.contextmanager
def foreign_site() -> Iterator[str]:
    """A second HTTP server on another port of 127.0.0.1 serving one empty HTML page:
    another origin (the port differs), as a malicious page on the same machine would be."""
    page = b"<!doctype html><html><head><title>elsewhere</title></head><body></body></html>"

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the name http.server calls
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args):  # quiet
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_a_page_of_another_origin_cannot_open_the_stream(browser, server, keyed_server):
    """The page's script opens ``ws://127.0.0.1:<port>/v1/stream``: the handshake is refused
    with 403 (Chromium says so in the console; the page sees only a failed connection,
    1006), on the server without a key and on the keyed one with the right key too. The
    same script on the server's own page opens the stream."""
    context = browser.new_context()
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    console: list[str] = []
    page.on("console", lambda msg: console.append(msg.text))
    try:
        with foreign_site() as site:
            page.goto(site + "/", wait_until="load")
            assert page.evaluate("location.origin") == site
            for srv, protocols in ((server, ["rodforce"]),
                                   (keyed_server, ["rodforce", f"key.{KEY}"])):
                url = f"ws://127.0.0.1:{srv.port}/v1/stream"
                got = page.evaluate(OPEN_STREAM, [url, protocols])
                assert got == {"opened": False, "code": 1006}
                assert any(url in c and "403" in c for c in console), console
        # the control: the same script from the server's own origin
        page.goto(keyed_server.base + "/viewer", wait_until="load")
        got = page.evaluate(OPEN_STREAM, [f"ws://127.0.0.1:{keyed_server.port}/v1/stream",
                                          ["rodforce", f"key.{KEY}"]])
        assert got == {"opened": True, "protocol": "rodforce"}
    finally:
        context.close()
