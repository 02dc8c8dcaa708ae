"""``rodforce track``: a sequence request solved without HTTP, by the route's own code."""

from __future__ import annotations

import copy
import functools
import json

import numpy as np
import pytest

from rodforce.app.cli import main as cli_main
from tests.helpers import without_timing


@functools.cache
def _request() -> dict:
    """A 6-frame sequence request (two held contacts, pushed), centred window of 3."""
    from rodforce.solver.evaluation.sequences import make_sequences

    seq = make_sequences(12, 1, "held_pushed", n_frames=6)[0]
    return seq.to_request(seq.noisy_frames(np.random.default_rng(12)),
                          tracking={"window_frames": 3})


@pytest.fixture
def request_body() -> dict:
    return copy.deepcopy(_request())


def test_track_prints_the_reply_of_the_sequence_route(client, request_body, tmp_path, capsys):
    src = tmp_path / "sequence.json"
    src.write_text(json.dumps(request_body))
    assert cli_main(["track", str(src)]) == 0
    reply = json.loads(capsys.readouterr().out)
    frames = request_body["frames"]
    assert [f["id"] for f in reply["frames"]] == [f["id"] for f in frames]
    assert reply["succeeded"] == len(frames) and reply["failed"] == 0
    assert reply["tracks"] and all(t["frames_seen"] >= 1 for t in reply["tracks"])
    track_ids = {t["track_id"] for t in reply["tracks"]}
    forces = [f for fr in reply["frames"] for f in fr["forces"]]
    assert forces and {f["track_id"] for f in forces} == track_ids
    # the same code as POST /v1/estimate/sequence: the same reply, timing aside
    r = client.post("/v1/estimate/sequence", json=request_body)
    assert r.status_code == 200
    assert without_timing(reply) == without_timing(r.json())


def test_track_exit_codes(request_body, tmp_path, capsys):
    # a bad frame: its error entry, the others solved, exit 1
    body = copy.deepcopy(request_body)
    body["frames"] = body["frames"][:2]
    body["frames"][1]["centerline"]["points"][0] = [0.0, "x"]
    src = tmp_path / "bad_frame.json"
    src.write_text(json.dumps(body))
    assert cli_main(["track", str(src), "--pretty"]) == 1
    out = capsys.readouterr().out
    reply = json.loads(out)
    assert "\n  " in out  # --pretty
    assert reply["failed"] == 1 and reply["frames"][0]["forces"]
    assert reply["frames"][1]["error"]["errors"][0]["field"] == "frames[1].centerline.points[0][1]"

    # an invalid request: exit 2, the field named, nothing on stdout
    body = {k: v for k, v in request_body.items() if k != "frames"}
    body["tracking"] = {"window_frames": 0}
    src.write_text(json.dumps(body))
    assert cli_main(["track", str(src)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "tracking.window_frames" in captured.err and "frames: " in captured.err

    # not JSON, or no file
    src.write_text("{")
    assert cli_main(["track", str(src)]) == 2
    assert str(src) in capsys.readouterr().err
    assert cli_main(["track", str(tmp_path / "missing.json")]) == 2
