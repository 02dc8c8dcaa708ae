"""The committed example requests are exactly what examples/make_examples.py generates."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

from rodforce.app.schemas import EstimateRequest
from tests.helpers import EXAMPLES


def _module():
    spec = importlib.util.spec_from_file_location("make_examples", EXAMPLES / "make_examples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_script_regenerates_the_committed_files_identically():
    files = _module().build()
    assert set(files) == {"frame_known.json", "frame_unknown.json", "truth.json"}
    for name, text in files.items():
        assert (EXAMPLES / name).read_text() == text, f"{name} is stale"


def test_check_mode_of_the_script_passes():
    run = subprocess.run([sys.executable, str(EXAMPLES / "make_examples.py"), "--check"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr


def test_examples_are_valid_requests_of_the_right_method():
    known = EstimateRequest.model_validate_json((EXAMPLES / "frame_known.json").read_text())
    unknown = EstimateRequest.model_validate_json((EXAMPLES / "frame_unknown.json").read_text())
    assert known.method == "known" and len(known.contacts.known_positions_mm) == 2
    assert unknown.method == "auto" and unknown.contacts.known_positions_mm is None
    truth = json.loads((EXAMPLES / "truth.json").read_text())
    # The known positions are the simulator's true contact positions (to 0.01 mm).
    for f, s in zip(truth["forces"], known.contacts.known_positions_mm, strict=True):
        assert abs(f["s_mm"] - s) <= 0.005 + 1e-9
