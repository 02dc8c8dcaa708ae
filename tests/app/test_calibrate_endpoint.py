"""``POST /v1/calibrate``, ``rodforce calibrate`` and the page ``/viewer/calibrate``.

The frames come from the nonlinear simulator (a uniform wire, two frames with known
loads, 0.1 mm noise); the solver's accuracy is tested in tests/solver/test_calibrate.py.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from rodforce.app.cli import main
from rodforce.solver.evaluation.calibration import make_wire, noisy
from tests.helpers import fields_of, running_app


@pytest.fixture(scope="module")
def wire():
    return make_wire(np.random.default_rng(11), "uniform", 2, n_held_back=0)


@pytest.fixture(scope="module")
def _body(wire) -> dict:
    rng = np.random.default_rng(12)
    frames = [{"id": f"f{i}",
               "centerline": {"points": np.round(noisy(sim, rng), 5).tolist(),
                              "order": "tip_to_base"},
               "loads": [{"s_mm": float(s), "force_mN": f.tolist()}
                         for s, f in zip(sim.load_s_mm, sim.forces_mN, strict=True)]}
              for i, sim in enumerate(wire.frames)]
    return {"frames": frames, "profile": {"kind": "constant"}}


@pytest.fixture
def body(_body) -> dict:
    return copy.deepcopy(_body)


def test_reply_shape(client, body, wire):
    r = client.post("/v1/calibrate", json=body)
    assert r.status_code == 200, r.text
    reply = r.json()
    assert set(reply) == {"profile", "fit", "warnings", "time_ms"}
    p = reply["profile"]
    assert p["kind"] == "constant" and "tip_Nmm2" not in p
    assert [len(row) for row in p["bending_stiffness_Nmm2"]] == [2, 2]
    assert [len(row) for row in p["ci95_Nmm2"]] == [3, 3]
    ei = p["bending_stiffness_Nmm2"][0][1]
    assert abs(ei / wire.body_Nmm2 - 1) < 0.02
    frames = reply["fit"]["frames"]
    assert [f["id"] for f in frames] == ["f0", "f1"]
    assert frames[0]["loads"][0]["s_mm"] == pytest.approx(body["frames"][0]["loads"][0]["s_mm"])
    assert len(frames[0]["shape_mm"]) == len(frames[0]["shape_s_mm"]) <= 101
    assert isinstance(reply["warnings"], list)
    # the table goes into an estimate request as it is
    est = {"centerline": body["frames"][0]["centerline"],
           "instrument": {"bending_stiffness_Nmm2": p["bending_stiffness_Nmm2"]},
           "contacts": {"known_positions_mm": [body["frames"][0]["loads"][0]["s_mm"]]}}
    assert client.post("/v1/estimate", json=est).status_code == 200


def test_soft_tip_fields(client, body):
    body["profile"] = {"kind": "soft_tip", "tip_length_range_mm": [5.0, 60.0]}
    p = client.post("/v1/calibrate", json=body).json()["profile"]
    for key in ("tip_length_mm", "tip_Nmm2", "body_Nmm2", "tip_length_ci95_mm",
                "tip_ci95_Nmm2", "body_ci95_Nmm2", "transition_mm"):
        assert key in p


@pytest.mark.parametrize(("value", "words"), [
    (450.0, "off the wire"),
    (199.0, "at the clamp"),  # the wire is 200 mm long
])
def test_422_for_a_load_off_the_wire_or_at_the_clamp(client, body, value, words):
    body["frames"][1]["loads"][0]["s_mm"] = value
    r = client.post("/v1/calibrate", json=body)
    assert r.status_code == 422
    assert fields_of(r.json()) == ["frames[1].loads[0].s_mm"]
    assert words in r.json()["message"]


def test_422_names_every_bad_frame(client, body):
    del body["frames"][0]["loads"][0]["s_mm"]
    body["frames"][1]["loads"][0]["force_mN"] = [1.0, 2.0, 3.0, 4.0]
    r = client.post("/v1/calibrate", json=body)
    assert r.status_code == 422
    assert fields_of(r.json()) == ["frames[0].loads[0].s_mm", "frames[1].loads[0].force_mN"]


def test_422_for_a_force_of_the_wrong_dimension(client, body):
    body["frames"][0]["loads"][0]["force_mN"] = [1.0, 2.0, 3.0]  # 3D force on a 2D frame
    r = client.post("/v1/calibrate", json=body)
    assert r.status_code == 422 and fields_of(r.json()) == ["frames[0].loads[0].force_mN"]
    assert "2 components" in r.json()["message"]


def test_422_for_a_bad_profile(client, body):
    body["profile"] = {"kind": "constant", "grid_mm": [0, 10]}
    r = client.post("/v1/calibrate", json=body)
    assert r.status_code == 422 and fields_of(r.json()) == ["profile.grid_mm"]


def test_cli_prints_the_reply(tmp_path, capsys, body):
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(body))
    assert main(["calibrate", str(path)]) == 0
    reply = json.loads(capsys.readouterr().out)
    assert reply["profile"]["kind"] == "constant" and len(reply["fit"]["frames"]) == 2


def test_cli_bad_input_names_the_field(tmp_path, capsys, body):
    body["frames"][0]["loads"][0]["s_mm"] = 999.0
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(body))
    assert main(["calibrate", str(path)]) == 2
    assert "frames[0].loads[0].s_mm" in capsys.readouterr().err


def test_the_page_is_served_and_needs_nothing_off_the_host(client):
    for url in ("/viewer/calibrate", "/static/calibrate.html"):
        r = client.get(url)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert "../static/vendor/plotly/plotly.min.js" in r.text
        assert "http://" not in r.text and "https://" not in r.text
    for asset in ("/static/calibrate.js", "/static/calibrate-example.json",
                  "/static/vendor/plotly/plotly.min.js"):
        assert client.get(asset).status_code == 200
    example = client.get("/static/calibrate-example.json").json()
    assert example["profile"]["kind"] == "soft_tip" and len(example["frames"]) == 5


def test_with_an_api_key_the_static_page_stays_open_and_the_route_needs_it(body):
    with running_app(workers=1, api_key="calib-key") as c:
        assert c.get("/static/calibrate.html").status_code == 200
        assert c.post("/v1/calibrate", json=body).status_code == 401
        r = c.post("/v1/calibrate", json=body, headers={"X-API-Key": "calib-key"})
        assert r.status_code == 200


@pytest.mark.slow  # a live server and a browser
def test_the_page_draws_the_example_in_a_browser(tmp_path):
    """Headless Chromium on ``rodforce serve``: the example is calibrated and drawn (the
    profile with its band, the frames' fit), with no console error and no request off
    the host."""
    import os
    import shutil
    import sys
    from pathlib import Path

    chromium = shutil.which("chromium")
    sync_api = pytest.importorskip("playwright.sync_api")
    if chromium is None:
        pytest.skip("Chromium is not installed")
    from tests.helpers import live_server

    env = {**os.environ, "RODFORCE_WORKERS": "1", "RODFORCE_LOG_LEVEL": "warning"}
    env.pop("RODFORCE_API_KEY", None)

    def argv(port: int) -> list[str]:
        return [str(Path(sys.executable).parent / "rodforce"), "serve", "--host", "127.0.0.1",
                "--port", str(port)]

    with live_server(argv, env, tmp_path, tmp_path) as srv, sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        page = browser.new_page()
        errors, off_host = [], []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda exc: errors.append(str(exc)))

        def route(r):
            if r.request.url.startswith(srv.base + "/") or r.request.url.startswith("data:"):
                r.continue_()
            else:
                off_host.append(r.request.url)
                r.abort()

        page.route("**/*", route)
        page.goto(srv.base + "/viewer/calibrate", wait_until="load")
        page.click("#example")
        page.wait_for_selector("#result:not([hidden])", timeout=60_000)
        assert "soft tip" in page.inner_text("#title")
        assert page.locator("#ei-plot .scatterlayer .trace").count() == 3
        assert page.locator("#fit-plot .scatterlayer .trace").count() == 15  # 5 frames × 3
        assert page.locator("#profile-table tbody tr").count() == 4
        browser.close()
    assert errors == [] and off_host == []
