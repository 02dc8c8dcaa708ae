"""The public library API: ``import rodforce`` (tests/app checks the HTTP side)."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import rodforce
from rodforce.app.render import estimate_response
from rodforce.app.schemas import EstimateRequest
from rodforce.solver.methods.estimate import estimate as solver_estimate

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = json.loads((ROOT / "examples" / "frame_known.json").read_text())


def test_public_names_are_documented_and_importable() -> None:
    for name in rodforce.__all__:
        obj = getattr(rodforce, name)
        if callable(obj):
            assert obj.__doc__, name
    assert rodforce.InputError.__mro__[1] is ValueError


def test_estimate_equals_the_request_path() -> None:
    pts = np.asarray(EXAMPLE["centerline"]["points"], dtype=float)
    lib = rodforce.estimate(pts, EXAMPLE["instrument"]["bending_stiffness_Nmm2"][0][1],
                            EXAMPLE["contacts"]["known_positions_mm"],
                            friction=EXAMPLE["friction"], anchor=EXAMPLE["anchor"])
    http = solver_estimate(EstimateRequest.model_validate(EXAMPLE).to_problem())
    assert [f.s_mm for f in lib.forces] == [f.s_mm for f in http.forces]
    np.testing.assert_allclose([f.force_mN for f in lib.forces],
                               [f.force_mN for f in http.forces], rtol=1e-12)
    assert lib.forces[0].ci95_range_mN == http.forces[0].ci95_range_mN
    assert estimate_response(lib)["forces"][0]["magnitude_mN"] == pytest.approx(70.83, abs=0.01)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"bending_stiffness_Nmm2": -5.0}, "instrument.bending_stiffness_Nmm2"),
    ({"bending_stiffness_Nmm2": [[10.0, 600.0], [5.0, 600.0]]},
     "instrument.bending_stiffness_Nmm2"),
    ({"known_positions_mm": [50.0, 50.0]}, "contacts.known_positions_mm"),
    ({"known_positions_mm": [500.0]}, "contacts.known_positions_mm"),
    ({"friction": {"coefficient": -1.0}}, "friction.coefficient"),
    ({"friction": {"coeficient": 0.2}}, "friction.coeficient"),
    ({"contacts": {"max_forces": 7}}, "contacts.max_forces"),
    ({"anchor": {"mode": "known"}}, "anchor"),
    ({"method": "magic"}, "method"),
    ({"time_limit_ms": 0.0}, "time_limit_ms"),
    ({"points_mm": np.zeros((5, 2))}, "centerline.points"),
    ({"points_mm": np.full((50, 2), np.nan)}, "centerline.points"),
    ({"points_mm": np.linspace(0, 1e-4, 100)[:, None] * [1.0, 0.0]}, "centerline.points"),
])
def test_bad_input_raises_input_error_naming_the_field(kwargs, field) -> None:
    args = {"points_mm": np.asarray(EXAMPLE["centerline"]["points"]),
            "bending_stiffness_Nmm2": 600.0, **kwargs}
    with pytest.raises(rodforce.InputError) as info:
        rodforce.estimate(**args)
    assert info.value.field == field
    assert str(info.value).startswith(field + ": ")


def test_library_and_http_give_the_same_message() -> None:
    body = {**EXAMPLE, "instrument": {"bending_stiffness_Nmm2": 1e9}}
    with pytest.raises(ValueError) as http:
        EstimateRequest.model_validate(body)
    with pytest.raises(rodforce.InputError) as lib:
        rodforce.estimate(np.asarray(EXAMPLE["centerline"]["points"]), 1e9)
    assert str(lib.value) in str(http.value)


def test_import_rodforce_does_not_load_the_solvers() -> None:
    code = "import sys, rodforce, rodforce.errors; print('cvxpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"


@pytest.mark.slow
def test_the_wheel_installs_only_the_rodforce_package(tmp_path) -> None:
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--wheel-dir", str(tmp_path), str(ROOT)], check=True, timeout=600)
    (wheel,) = tmp_path.glob("rodforce-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"rodforce", next(t for t in tops if t.endswith(".dist-info"))}
    for sub in ("app/cli.py", "solver/methods/estimate.py", "solver/simulate/rod.py",
                "constraints/friction.py", "api.py", "errors.py"):
        assert f"rodforce/{sub}" in names, sub
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("METADATA")))
    assert b"License-Expression: LicenseRef-Proprietary" in meta
    assert b"Provides-Extra: service" in meta and b"Provides-Extra: scip" in meta
