"""POST /v1/estimate/batch: order, per-frame errors, shared settings, limits."""

from __future__ import annotations

import numpy as np

from tests.helpers import fields_of, running_app


def _batch(known: dict, frames: list[dict]) -> dict:
    shared = {k: v for k, v in known.items() if k != "centerline"}
    return {**shared, "frames": frames}


def _shifted(known: dict, dx: float) -> dict:
    return {"points": [[x + dx, y] for x, y in known["centerline"]["points"]]}


def test_batch_keeps_order_and_gives_bad_frames_their_own_error(client, known):
    cl = known["centerline"]
    frames = [
        {"id": "f0", "centerline": cl},
        {"id": "f1", "centerline": {"points": cl["points"][:3]}},
        {"id": 2, "centerline": _shifted(known, 5.0)},
        {"id": "f3", "centerline": cl, "contacts": {"known_positions_mm": [900.0]}},
        {"id": "f4", "centerline": cl, "colour": "red"},
        "not a frame",
        {"id": "f6", "centerline": _shifted(known, -3.0)},
    ]
    r = client.post("/v1/estimate/batch", json=_batch(known, frames))
    assert r.status_code == 200, r.text
    out = r.json()
    assert [it["index"] for it in out["results"]] == list(range(len(frames)))
    assert [it["id"] for it in out["results"]] == ["f0", "f1", 2, "f3", "f4", None, "f6"]
    assert [it["ok"] for it in out["results"]] == [True, False, True, False, False, False, True]
    assert (out["succeeded"], out["failed"]) == (3, 4)
    errs = {it["index"]: fields_of(it["error"]) for it in out["results"] if not it["ok"]}
    assert errs[1] == ["frames[1].centerline.points"]
    assert errs[3] == ["frames[3].contacts.known_positions_mm"]
    assert errs[4] == ["frames[4].colour"]
    assert errs[5] == ["frames[5]"]
    # A translated frame gives the same forces (the anchor is free), at shifted positions.
    single = client.post("/v1/estimate", json=known).json()
    for i, dx in ((0, 0.0), (2, 5.0), (6, -3.0)):
        res = out["results"][i]["result"]
        np.testing.assert_allclose([f["force_mN"] for f in res["forces"]],
                                   [f["force_mN"] for f in single["forces"]], atol=1e-6)
        np.testing.assert_allclose([f["position_mm"][0] for f in res["forces"]],
                                   [f["position_mm"][0] + dx for f in single["forces"]],
                                   atol=1e-6)


def test_batch_shared_settings_apply_and_frames_may_override(client, known):
    cl = known["centerline"]
    frames = [{"centerline": cl}, {"centerline": cl, "contacts": {"known_positions_mm": [47.6]}}]
    out = client.post("/v1/estimate/batch", json=_batch(known, frames)).json()
    assert [len(it["result"]["forces"]) for it in out["results"]] == [2, 1]


def test_batch_shell_errors_are_422(client, known):
    r = client.post("/v1/estimate/batch", json=_batch(known, []))
    assert r.status_code == 422 and fields_of(r.json()) == ["frames"]
    r = client.post("/v1/estimate/batch", json={"frames": {"a": 1},
                                                 "instrument": known["instrument"]})
    assert r.status_code == 422 and fields_of(r.json()) == ["frames"]
    bad = _batch(known, [{"centerline": known["centerline"]}])
    bad["instrument"] = {"bending_stiffness_Nmm2": -1}
    r = client.post("/v1/estimate/batch", json=bad)
    assert r.status_code == 422
    assert fields_of(r.json()) == ["instrument.bending_stiffness_Nmm2"]


def test_batch_size_is_limited(known):
    with running_app(workers=1, max_batch_frames=2) as c:
        frames = [{"centerline": known["centerline"]}] * 3
        r = c.post("/v1/estimate/batch", json=_batch(known, frames))
    assert r.status_code == 422
    assert fields_of(r.json()) == ["frames"]
    assert "RODFORCE_MAX_BATCH_FRAMES" in r.json()["message"]
