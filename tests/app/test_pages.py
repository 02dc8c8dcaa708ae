"""The browser's routes without a browser: the landing page, the offline docs pages, the
static assets, the built-in examples, the packaged files, and the viewer's pure logic
(``app/viewer/static/logic.js``, run with node when it is installed).

The pages in a real browser (no console errors, no request off the host, the drawings)
are tested in ``test_viewer_browser.py``.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import zipfile
from html.parser import HTMLParser

import numpy as np
import pytest

from rodforce.app.pages import INDEX_JSON, wants_html
from rodforce.app.schemas import EstimateRequest
from rodforce.app.sequence_schemas import SequenceRequest
from rodforce.app.viewer import EXAMPLES, EXAMPLES_DIR, STATIC_DIR
from tests.helpers import EXAMPLES as REPO_EXAMPLES
from tests.helpers import REPO, running_app

EXAMPLE_NAMES = ["frame_known", "frame_unknown", "frame_slicer", "sequence"]
HTML = {"Accept": "text/html,application/xhtml+xml,application/xml;q=0.9,*/*;q=0.8"}
KEY = "pages-test-key"
URL_RE = re.compile(r"""(?:https?:)?//[^\s"'<>)]+""")


class _Refs(HTMLParser):
    """Every ``href`` and ``src`` of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []  # (tag, attribute, value)

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("href", "src") and value is not None:
                self.refs.append((tag, name, value))


def refs(html: str) -> list[tuple[str, str, str]]:
    parser = _Refs()
    parser.feed(html)
    return parser.refs


def off_host_urls(text: str) -> list[str]:
    """Absolute URLs in a page (anything with a scheme or ``//host``)."""
    return URL_RE.findall(text)


# -- the landing page -----------------------------------------------------------------------
def test_landing_page_links_viewer_docs_health_metrics_and_examples(client):
    r = client.get("/", headers=HTML)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "Accept" in r.headers["vary"]
    links = {v for tag, _, v in refs(r.text) if tag == "a"}
    for target in ("viewer", "docs", "redoc", "openapi.json", "healthz", "readyz", "metrics",
                   "v1/examples"):
        assert target in links, target
    for name in EXAMPLE_NAMES:
        assert f"viewer?example={name}" in links
    assert off_host_urls(r.text) == []
    for _, _, v in refs(r.text):  # every link and asset is served by this app
        assert client.get("/" + v).status_code == 200, v


def test_landing_json_for_clients_that_do_not_ask_for_html(client):
    for accept in ("application/json", "*/*", None,
                   "text/html;q=0.5, application/json"):
        r = client.get("/", headers={"Accept": accept} if accept else {})
        assert r.headers["content-type"] == "application/json", accept
        assert r.json() == INDEX_JSON
    assert INDEX_JSON["docs"] == "/docs" and INDEX_JSON["viewer"] == "/viewer"


@pytest.mark.parametrize("accept, html", [
    ("text/html", True), ("text/html,*/*;q=0.8", True), ("application/xhtml+xml", True),
    ("application/json, text/html", True), ("application/json;q=1, text/html;q=0.9", False),
    ("*/*", False), ("", False), (None, False), ("text/html;q=0", False),
    ("text/html;q=abc", False)])
def test_content_negotiation(accept, html):
    assert wants_html(accept) is html


# -- docs pages and static assets -----------------------------------------------------------
@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_docs_pages_use_only_local_assets(client, path):
    r = client.get(path)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert off_host_urls(r.text) == [], "no CDN, no Google Fonts"
    assert "fonts.googleapis" not in r.text and "cdn.jsdelivr" not in r.text
    assets = [v for _, _, v in refs(r.text)]
    assert assets and all(v.startswith("/static/vendor/") for v in assets), assets
    for v in assets:
        assert client.get(v).status_code == 200, v
    assert "/openapi.json" in r.text
    if path == "/redoc":  # the fonts FastAPI's default page takes from Google
        assert "/static/vendor/fonts/fonts.css" in assets
        css = client.get("/static/vendor/fonts/fonts.css").text
        fonts = re.findall(r"url\(\./([^)]+)\)", css)
        assert len(fonts) == 6 and {"Montserrat", "Roboto"} <= set(re.findall(r"'(\w+)'", css))
        for f in fonts:
            r = client.get(f"/static/vendor/fonts/{f}")
            assert r.status_code == 200 and r.headers["content-type"] == "font/woff2"
    else:
        assert client.get("/docs/oauth2-redirect").status_code == 200
        assert "validatorUrl" in r.text  # no badge fetched from validator.swagger.io


def test_fastapi_default_docs_are_off_and_ours_are_documented_nowhere(client):
    spec = client.get("/openapi.json").json()
    for path in ("/", "/viewer", "/docs", "/redoc", "/favicon.ico"):
        assert path not in spec["paths"]
    assert "/v1/examples" in spec["paths"] and "/v1/examples/{name}" in spec["paths"]


@pytest.mark.parametrize("path, content_type", [
    ("/static/viewer.js", "text/javascript"),
    ("/static/logic.js", "text/javascript"),
    ("/static/viewer.css", "text/css"),
    ("/static/favicon.svg", "image/svg+xml"),
    ("/favicon.ico", "image/png"),
    ("/static/vendor/plotly/plotly.min.js", "text/javascript"),
    ("/static/vendor/swagger-ui/swagger-ui-bundle.js", "text/javascript"),
    ("/static/vendor/swagger-ui/swagger-ui.css", "text/css"),
    ("/static/vendor/redoc/redoc.standalone.js", "text/javascript"),
    ("/static/vendor/fonts/fonts.css", "text/css"),
    ("/static/vendor/VERSIONS.txt", "text/plain"),
])
def test_static_assets_are_served_with_their_content_types(client, path, content_type):
    r = client.get(path)
    assert r.status_code == 200 and r.content
    assert r.headers["content-type"].split(";")[0] == content_type
    if path.startswith("/static/"):  # cached by the browser between pages
        assert client.get(path, headers={"If-None-Match": r.headers["etag"]}).status_code == 304


def test_static_folder_does_not_serve_outside_it(client):
    assert client.get("/static/../pages.py").status_code == 404
    assert client.get("/static/nothing.js").status_code == 404


def test_vendored_libraries_are_pinned_licensed_and_fetch_nothing():
    vendor = STATIC_DIR / "vendor"
    versions = (vendor / "VERSIONS.txt").read_text()
    for folder, package in (("swagger-ui", "swagger-ui-dist 5."), ("redoc", "redoc 2."),
                            ("plotly", "plotly.js-dist-min "), ("fonts", "@fontsource/roboto ")):
        assert package in versions and f"-> {folder}/" in versions
        assert any(p.name.startswith("LICENSE") for p in (vendor / folder).iterdir()), folder
    assert re.findall(r"sha256:[0-9a-f]{64}", versions).__len__() == 5
    # ReDoc 2's side bar logo comes from cdn.redoc.ly: patched out (app/viewer/vendor.py)
    redoc = (vendor / "redoc" / "redoc.standalone.js").read_text()
    assert "cdn.redoc.ly" not in redoc and "patched redoc/redoc.standalone.js" in versions
    size = sum(p.stat().st_size for p in vendor.rglob("*") if p.is_file())
    assert size < 10e6, f"{size / 1e6:.1f} MB vendored"


def test_viewer_page_loads_only_local_scripts(client):
    r = client.get("/viewer")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert off_host_urls(r.text) == []
    assets = {v for tag, _, v in refs(r.text) if tag in ("script", "link")}
    assert {"static/viewer.js", "static/vendor/plotly/plotly.min.js",
            "static/viewer.css"} <= assets
    for v in assets:
        assert client.get("/" + v).status_code == 200, v
    for name in ("viewer.js", "logic.js"):  # the viewer's own code fetches nothing off host
        assert off_host_urls((STATIC_DIR / name).read_text()) == [], name
    assert client.get("/viewer/").status_code in (200, 307)


# -- built-in examples ----------------------------------------------------------------------
def test_examples_are_listed_in_order_with_their_route(client):
    r = client.get("/v1/examples")
    assert r.status_code == 200
    items = r.json()["examples"]
    assert [e["name"] for e in items] == EXAMPLE_NAMES
    for e in items:
        assert e["request"] == f"/v1/examples/{e['name']}"
        assert e["viewer"] == f"/viewer?example={e['name']}"
        assert e["post_to"] == ("/v1/estimate/sequence" if e["kind"] == "sequence"
                                else "/v1/estimate")
        assert e["title"] and e["description"]


@pytest.mark.parametrize("name", EXAMPLE_NAMES)
def test_each_example_is_a_valid_request_that_solves(client, name):
    r = client.get(f"/v1/examples/{name}")
    assert r.status_code == 200
    body = r.json()
    if name == "sequence":
        req = SequenceRequest.model_validate(body)
        assert len(req.frames) == 12 and req.tracking.window_frames == 8
        reply = client.post("/v1/estimate/sequence", json=body)
        assert reply.status_code == 200, reply.text
        out = reply.json()
        assert out["failed"] == 0 and len(out["tracks"]) >= 2
        # one contact, then a second one appears (at frame 3 in the simulation)
        assert [len(f["forces"]) for f in out["frames"]][:3] == [1, 1, 1]
        assert len(out["frames"][-1]["forces"]) == 2
    else:
        req = EstimateRequest.model_validate(body)
        if name == "frame_slicer":
            assert req.centerline.slicer_markups is not None
            assert req.centerline.slicer_markups.markups[0].coordinateSystem == "LPS"
        reply = client.post("/v1/estimate", json=body)
        assert reply.status_code == 200, reply.text
        assert len(reply.json()["forces"]) == 2


def test_v1_example_is_the_first_example(client):
    assert client.get("/v1/example").json() == client.get("/v1/examples/frame_known").json()


def test_unknown_example_is_a_404_naming_the_examples(client):
    r = client.get("/v1/examples/frame_nope")
    assert r.status_code == 404
    body = r.json()
    assert body["error"] == "not_found" and body["errors"][0]["field"] == "name"
    assert body["message"].startswith("examples/frame_nope: no built-in example")
    assert all(n in body["message"] for n in EXAMPLE_NAMES)


def test_examples_need_the_key_like_the_rest_of_v1():
    with running_app(workers=1, api_key=KEY) as keyed:
        assert keyed.get("/v1/examples").status_code == 401
        assert keyed.get("/v1/examples/frame_known").status_code == 401
        r = keyed.get("/v1/examples/frame_known", headers={"X-API-Key": KEY})
        assert r.status_code == 200
        for path in ("/docs", "/redoc"):
            assert keyed.get(path).status_code == 200
        assert keyed.get("/", headers=HTML).status_code == 200


def test_viewer_and_assets_are_open_when_the_service_has_a_key():
    with running_app(workers=1, api_key=KEY) as keyed:
        for path in ("/viewer", "/static/viewer.js", "/static/vendor/swagger-ui/swagger-ui.css",
                     "/favicon.ico"):
            assert keyed.get(path).status_code == 200, path


def test_packaged_examples_are_the_repository_examples():
    """The service serves app/viewer/examples (package data); examples/ is what the docs and
    the scripts name. examples/make_examples.py writes both."""
    assert sorted(p.name for p in EXAMPLES_DIR.glob("*.json")) == sorted(
        f"{n}.json" for n in EXAMPLE_NAMES)
    for e in EXAMPLES:
        assert e.path.read_bytes() == (REPO_EXAMPLES / e.path.name).read_bytes(), e.name
    from rodforce.app.settings import DEFAULT_EXAMPLE

    assert DEFAULT_EXAMPLE == EXAMPLES[0].path


def test_make_examples_regenerates_the_viewer_examples():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_examples",
                                                  REPO_EXAMPLES / "make_examples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    files = mod.build_viewer()
    assert set(files) == {"frame_slicer.json", "sequence.json"}
    for name, text in files.items():
        assert (REPO_EXAMPLES / name).read_text() == text, f"{name} is stale"
    assert set(mod.PACKAGED_NAMES) == {f"{n}.json" for n in EXAMPLE_NAMES}


@pytest.mark.slow
def test_the_wheel_ships_pages_assets_and_examples(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--wheel-dir", str(tmp_path), str(REPO)], check=True, timeout=600)
    (wheel,) = tmp_path.glob("rodforce-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    base = "rodforce/app/viewer/"
    wanted = ["home.html", "viewer.html", "static/viewer.js", "static/logic.js",
              "static/viewer.css", "static/favicon.svg", "static/favicon.png",
              "static/vendor/VERSIONS.txt", "static/vendor/plotly/plotly.min.js",
              "static/vendor/swagger-ui/swagger-ui-bundle.js",
              "static/vendor/redoc/redoc.standalone.js", "static/vendor/fonts/fonts.css",
              *[f"examples/{n}.json" for n in EXAMPLE_NAMES]]
    for f in wanted:
        assert base + f in names, f
    on_disk = {str(p.relative_to(STATIC_DIR)) for p in STATIC_DIR.rglob("*") if p.is_file()}
    shipped = {n[len(base + "static/"):] for n in names if n.startswith(base + "static/")}
    assert on_disk <= shipped, on_disk - shipped


# -- the viewer's logic, run by node ---------------------------------------------------------
NODE = shutil.which("node")
LOGIC = STATIC_DIR / "logic.js"


def run_logic(script: str) -> object:
    """Run ``script`` (an ES module body with ``L`` = logic.js) under node; its stdout JSON."""
    code = f"import * as L from {json.dumps(LOGIC.as_uri())};\n{script}"
    out = subprocess.run([NODE, "--input-type=module", "-e", code], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


needs_node = pytest.mark.skipif(NODE is None, reason="node is not installed: the viewer's "
                                "logic is still tested in Chromium (test_viewer_browser.py)")


@needs_node
def test_logic_track_colours_are_the_plots_palette():
    from rodforce.app.plot import OKABE_ITO, track_color

    got = run_logic("console.log(JSON.stringify({colors: [1,2,3,4,5,6,7,8,9,17,null].map("
                    "L.trackColor), palette: L.OKABE_ITO}));")
    assert got["palette"] == list(OKABE_ITO)
    assert got["colors"][:10] == [track_color(t) for t in (1, 2, 3, 4, 5, 6, 7, 8, 9, 17)]
    assert got["colors"][-1] == "#808080"
    assert len(set(got["colors"][:8])) == 8  # distinct for the first eight tracks


@needs_node
def test_logic_number_formatting_is_one_decimal_in_mN():
    got = run_logic("console.log(JSON.stringify([L.fmt(70.849), L.fmt(139.45001), L.fmt(-0.04),"
                    " L.fmt(null), L.fmt(NaN), L.fmt(3.14159, 3), L.fmtRange([1.26, 2.34]),"
                    " L.fmtRange(null), L.magnitudeRange({magnitude_mN: 10, ci95_mN: 2}),"
                    " L.magnitudeRange({magnitude_mN: 10, ci95_range_mN: [8, 13]})]));")
    assert got == ["70.8", "139.5", "0.0", "–", "–", "3.142", "1.3–2.3", "–", [8, 12], [8, 13]]


@needs_node
def test_logic_arrows_point_at_the_contact_and_scale_with_magnitude():
    from rodforce.app.plot import ARROW_FRACTION, MIN_ARROW_FRACTION

    got = run_logic("""
const forces = [{position_mm: [10, 0], force_mN: [0, -100]},
                {position_mm: [50, 5], force_mN: [30, 40]},
                {position_mm: [80, 0], force_mN: [0, 1]}];
const a = L.arrows(forces, 200);
const b = L.arrows(forces.slice(1, 2), 200, 100);  // a sequence's common scale
const lab = L.labelAnchor(a[0], 4);
console.log(JSON.stringify({a, b, lab}));""")
    a = got["a"]
    assert a[0]["head"] == [10, 0] and a[0]["tail"] == pytest.approx([10, 200 * ARROW_FRACTION])
    assert a[0]["length"] == pytest.approx(ARROW_FRACTION * 200)  # the largest force
    assert a[1]["length"] == pytest.approx(ARROW_FRACTION * 200 * 50 / 100)  # |F| = 50
    assert np.allclose(np.subtract(a[1]["head"], a[1]["tail"]) / a[1]["length"], [0.6, 0.8])
    assert a[2]["length"] == pytest.approx(MIN_ARROW_FRACTION * 200)  # not a dot
    assert got["b"][0]["length"] == pytest.approx(ARROW_FRACTION * 200 * 0.5)
    lab = got["lab"]  # beyond the tail, away from the head, anchored at its bottom
    assert lab["y"] == pytest.approx(a[0]["tail"][1] + 4) and lab["yanchor"] == "bottom"


@needs_node
def test_logic_track_series_matches_the_plot_modules():
    """The viewer's time plot and ``rodforce plot``'s sequence figure draw the same series."""
    from rodforce.app.plot import track_series
    from tests.helpers import sequence_reply

    reply = sequence_reply()
    got = run_logic(f"const r = {json.dumps(reply)};\n"
                    "const s = L.trackSeries(r);\n"
                    "const live = {frames: r.frames.map((f, i) => (i === 1 ? null : f))};\n"
                    "console.log(JSON.stringify({s, band: L.bandPolygon(s.tracks[1]),"
                    " top: L.maxMagnitude(r), delays: L.frameDelays(r.frames),"
                    " live: L.trackSeries(live, r.frames), nolive: L.trackSeries(live)}));")
    x_label, series, failed = track_series(reply)
    s = got["s"]
    assert s["title"] == x_label and s["failedX"] == pytest.approx(failed)
    assert [t["trackId"] for t in s["tracks"]] == list(series)
    for t in s["tracks"]:
        ref = series[t["trackId"]]
        for key, ref_key in (("x", "x"), ("magnitude", "magnitude"), ("lo", "magnitude_lo"),
                             ("hi", "magnitude_hi"), ("s", "s")):
            mine = np.array([np.nan if v is None else v for v in t[key]], float)
            assert np.allclose(mine, ref[ref_key], equal_nan=True), (t["trackId"], key)
    band = got["band"]  # track 2: two runs (frames 0-1, 3-5 minus the failed 3) -> 2 polygons
    assert band["x"].count(None) == 1
    assert got["top"] == pytest.approx(100.0)
    assert got["delays"] == pytest.approx([1000 / 15] * 5)
    # a live view with frame 1 skipped: times from the request, a gap where it is missing
    live = got["live"]
    assert live["title"] == "time t (s)" and got["nolive"]["title"] == "frame index"
    x = live["tracks"][0]["x"]
    assert x[0] == 0.0 and x[1] is None and x[2] == pytest.approx(2 / 15)


@needs_node
def test_logic_slicer_points_are_read_as_the_service_reads_them():
    from rodforce.app.slicer import SlicerMarkups, curve_points_lps_mm

    doc = {"markups": [
        {"type": "Fiducial", "controlPoints": [{"position": [9, 9, 9]}]},
        {"type": "Curve", "coordinateSystem": "RAS", "coordinateUnits": ["um", "UCUM", "um"],
         "controlPoints": [{"position": [1000.0, 2000.0, 3000.0]},
                           {"position": [1, 1, 1], "positionStatus": "undefined"},
                           {"position": [4000.0, -5000.0, 6000.0]}]}]}
    got = run_logic(f"const d = {json.dumps(doc)};\n"
                    "console.log(JSON.stringify({p: L.slicerPoints(d),"
                    " c: L.centerlinePoints({slicer_markups: d}),"
                    " px: L.centerlinePoints({points: [[1, 2], [3, 4]], units: 'px',"
                    " pixel_spacing_mm: 0.5}), names: L.axisNames('LPS', 3),"
                    " xyz: L.axisNames('xyz', 2)}));")
    ref, _ = curve_points_lps_mm(SlicerMarkups.model_validate(doc))
    assert np.allclose(got["p"], ref) and len(got["p"]) == len(ref) == 2
    assert got["c"]["frame"] == "LPS" and got["c"]["dim"] == 3
    assert got["px"]["points"] == [[0.5, 1.0], [1.5, 2.0]]
    assert [n[0] for n in got["names"]] == ["L", "P", "S"]
    assert got["xyz"] == ["x (mm)", "y (mm)"]


@needs_node
def test_logic_input_kinds_wrapping_and_errors():
    examples = {e.name: e.load() for e in EXAMPLES}
    doc = examples["frame_slicer"]["centerline"]["slicer_markups"]
    got = run_logic(f"const ex = {json.dumps(examples)}; const doc = {json.dumps(doc)};\n"
                    "console.log(JSON.stringify({kinds: Object.fromEntries(Object.entries(ex)"
                    ".map(([k, v]) => [k, L.inputKind(v)])), slicer: L.inputKind(doc),"
                    " reply: L.inputKind({frames: [], tracks: []}), none: [L.inputKind([]),"
                    " L.inputKind(null), L.inputKind({a: 1})],"
                    " wrapped: L.wrapSlicer({markups: []}, {bendingStiffness: '600'}),"
                    " bare: L.wrapSlicer({markups: []}, {bendingStiffness: ''}),"
                    " settings: Object.keys(L.streamSettings(ex.sequence)),"
                    " err: L.errorLines(422, {error: 'invalid_request', message: 'a: b; c: d',"
                    " errors: [{field: 'a', message: 'b'}, {field: 'c', message: 'd'}]}),"
                    " html: L.errorLines(502, null)}));")
    assert got["kinds"] == {"frame_known": "frame", "frame_unknown": "frame",
                            "frame_slicer": "frame", "sequence": "sequence"}
    assert got["slicer"] == "slicer" and got["reply"] == "reply"
    assert got["none"] == [None, None, None]
    assert got["wrapped"] == {"centerline": {"slicer_markups": {"markups": []}},
                              "instrument": {"bending_stiffness_Nmm2": 600}}
    assert "instrument" not in got["bare"]  # the API's 422 then says it is required
    assert "frames" not in got["settings"] and "tracking" in got["settings"]
    assert got["err"] == {"message": "a: b; c: d", "fields": ["a: b", "c: d"],
                          "code": "invalid_request"}
    assert got["html"]["message"].startswith("HTTP 502")


@needs_node
def test_logic_position_band_follows_the_wire():
    shape = [[float(x), 0.0] for x in range(0, 101, 2)]  # a straight wire, s = x
    s = [p[0] for p in shape]
    noisy = [[float(x), 0.3 * (-1) ** x] for x in range(0, 101)]  # zig-zag: longer polyline
    got = run_logic(f"const shape = {json.dumps(shape)}, s = {json.dumps(s)};\n"
                    f"const noisy = {json.dumps(noisy)};\n"
                    "const f = {s_mm: 40, position_mm: [40, 0], s_ci95_range_mm: [37.5, 43]};\n"
                    "const fitted = L.wireCurve({fit: {shape_mm: shape, shape_s_mm: s}}, []);\n"
                    "const measured = L.wireCurve({fit: {point_order: 'tip_to_base'}}, noisy);\n"
                    "console.log(JSON.stringify({a: L.bandPoints(f, fitted),"
                    " b: L.bandPoints(f, measured), fitted: fitted.fitted,"
                    " none: L.bandPoints({s_mm: 1, position_mm: [1, 0]}, fitted),"
                    " at: L.pointAt(shape, s, 51)}));")
    assert got["fitted"] is True and got["none"] is None
    assert got["a"][0] == pytest.approx([37.5, 0]) and got["a"][-1] == pytest.approx([43, 0])
    assert got["at"] == pytest.approx([51, 0])
    # on measured points the band is placed around the contact point, not at s from the tip
    xs = [p[0] for p in got["b"]]
    assert min(xs) == pytest.approx(37.5, abs=0.6) and max(xs) == pytest.approx(43, abs=0.6)


def test_artifacts_folder_is_ignored_by_git():
    assert "tests/artifacts/" in (REPO / ".gitignore").read_text().split()


def test_ci_installs_chromium_for_the_browser_tests():
    text = (REPO / ".ci" / "run").read_text()
    assert "command -v chromium" in text and "apt-get install" in text


def test_docs_page_describes_the_viewer():
    text = (REPO / "docs" / "viewer.md").read_text()
    for word in ("/viewer", "/v1/examples", "/v1/stream", "LPS", "API key", "VERSIONS.txt"):
        assert word in text, word
