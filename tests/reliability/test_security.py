"""Security properties of the running service.

- It runs as an unprivileged user with nothing writable: no home, no temporary
  directory, a read-only working directory (as in the image, run read-only).
- Nothing of a frame's content reaches the logs, whatever happens to the frame
  (solved, refused, a solver falling back, a bug).
- Python warnings from numerical code become JSON log lines like everything else.
- Listening beyond loopback without an API key is warned about at start-up.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from rodforce.app.server import exposure_warning
from rodforce.solver.methods import estimate as est
from tests.helpers import EXAMPLES, REPO, running_app

pytestmark = pytest.mark.slow  # long: live servers, fuzzing, SCIP

KNOWN = json.loads((EXAMPLES / "frame_known.json").read_text())
UNKNOWN = json.loads((EXAMPLES / "frame_unknown.json").read_text())
UID = 10001  # the image's user


def _call(port: int, path: str, body: dict | None = None, key: str = "k") -> tuple[int, dict]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data,
                                 headers={"Content-Type": "application/json", "X-API-Key": key})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def _as_user(*argv: str) -> list[str]:
    return ["setpriv", f"--reuid={UID}", f"--regid={UID}", "--clear-groups", *argv]


def _interpreter() -> tuple[str, str | None] | None:
    """A Python the unprivileged user can run, and the site directory it must add: this
    one (nothing to add), or (when this one sits under a private home, as a pyenv venv
    may) the system's Python of the same version with this environment's site-packages,
    added as a site directory so that the editable install's path hooks run. None when
    the user cannot read the checkout itself (a clone under a private directory, such as
    one made by ``mktemp -d``)."""
    if subprocess.run(_as_user("test", "-r", str(REPO / "app" / "cli.py"))).returncode != 0:
        return None
    if subprocess.run(_as_user("test", "-x", sys.executable)).returncode == 0:
        return sys.executable, None
    system = Path(f"/usr/bin/python{sys.version_info.major}.{sys.version_info.minor}")
    site = next((p for p in sys.path if p.endswith("site-packages")), None)
    if system.exists() and site:
        return str(system), site
    return None


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                    reason="needs root and setpriv to drop to an unprivileged user")
def test_serves_as_an_unprivileged_user_with_nothing_writable(tmp_path):
    from tests.helpers import free_port

    found = _interpreter()
    if found is None:
        pytest.skip("no Python and checkout that the unprivileged user can run and read")
    python, site = found

    cwd = tmp_path / "ro"
    cwd.mkdir()
    os.chmod(tmp_path, 0o755)
    os.chmod(cwd, 0o555)  # owned by root: read-only for the service's user
    port = free_port()
    env = {"PATH": "/usr/bin:/bin", "HOME": "/nonexistent", "TMPDIR": "/nonexistent",
           "PYTHONDONTWRITEBYTECODE": "1",
           "OPENBLAS_NUM_THREADS": "1", "RODFORCE_API_KEY": "k", "RODFORCE_WORKERS": "1"}
    start = ("import site, sys; site.addsitedir(sys.argv.pop(1)); "
             "from rodforce.app.cli import main; sys.exit(main(sys.argv[1:]))")
    head = [python, "-m", "rodforce.app.cli"] if site is None else [python, "-c", start, site]
    argv = _as_user(*head, "serve", "--host", "127.0.0.1", "--port", str(port))
    before = set(Path("/tmp").iterdir())
    log = tmp_path / "stderr"
    with open(log, "wb") as err:
        proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        t0 = time.monotonic()
        while True:
            try:
                if _call(port, "/readyz")[0] == 200:
                    break
            except OSError:
                pass
            assert proc.poll() is None and time.monotonic() - t0 < 90, log.read_text()[-2000:]
            time.sleep(0.2)
        status = Path(f"/proc/{proc.pid}/status").read_text()
        assert f"Uid:\t{UID}\t{UID}" in status  # really not root
        for method in ("known", "convex", "global", "paper"):
            body = KNOWN if method == "known" else {**UNKNOWN, "method": method}
            assert _call(port, "/v1/estimate", body)[0] == 200, method
        batch = {"frames": [{"centerline": KNOWN["centerline"]}],
                 "contacts": KNOWN["contacts"], "method": "known",
                 "instrument": KNOWN["instrument"]}
        assert _call(port, "/v1/estimate/batch", batch)[1]["succeeded"] == 1
        sim = {"loads": [{"s_mm": 20, "normal_mN": 30}], "n_nodes": 11}
        assert _call(port, "/v1/simulate", sim)[0] == 200  # the child process too
        assert _call(port, "/v1/example")[0] == 200
    finally:
        proc.terminate()
        proc.wait(20)
    text = log.read_text()
    assert "Permission denied" not in text and "Read-only" not in text, text[-2000:]
    assert list(cwd.iterdir()) == []
    created = [p for p in set(Path("/tmp").iterdir()) - before if p.stat().st_uid == UID]
    assert created == []


def test_no_frame_content_reaches_the_logs(monkeypatch):
    """Solved, refused, fallen back and crashed frames: the log has no coordinate."""
    records: list[str] = []
    formatter = __import__("rodforce.app.jsonlog", fromlist=["JsonFormatter"]).JsonFormatter()
    handler = logging.Handler()
    handler.emit = lambda rec: records.append(formatter.format(rec))
    with running_app(workers=1) as c:
        log = c.app.state.service.log
        log.addHandler(handler)
        try:
            bad = json.loads(json.dumps(KNOWN))
            bad["centerline"]["points"][5][1] = 1e9  # refused, naming the index
            assert c.post("/v1/estimate", json=KNOWN).status_code == 200
            assert c.post("/v1/estimate", json=bad).status_code == 422
            real = est.METHODS["global"]

            def broken(problem, model):
                raise IndexError(f"bug near {problem.points_mm[7].tolist()}")  # a leaky bug

            monkeypatch.setitem(est.METHODS, "global", broken)
            assert c.post("/v1/estimate", json={**UNKNOWN, "method": "global"}).status_code \
                == 200
            monkeypatch.setitem(est.METHODS, "convex", broken)
            assert c.post("/v1/estimate", json={**UNKNOWN, "method": "global"}).status_code \
                == 500
            monkeypatch.setitem(est.METHODS, "global", real)
        finally:
            log.removeHandler(handler)
    text = "\n".join(records)
    assert "solver fallback" in text and "internal error" in text
    coords = {f"{v:.4f}".rstrip("0") for p in KNOWN["centerline"]["points"][:40] for v in p}
    coords |= {json.dumps(v) for p in UNKNOWN["centerline"]["points"][:40] for v in p}
    leaked = sorted(c for c in coords if c in text and len(c) > 5)
    # The one deliberate leak is the injected bug's own message, in the 500's traceback.
    tb = [r for r in records if '"internal error in a solve"' in r]
    assert all(any(c in r for r in tb) for c in leaked), leaked
    assert not [c for c in leaked if any(c in r for r in records if r not in tb)]


def test_numerical_warnings_are_json_log_lines():
    code = (
        "import logging, logging.config, warnings\n"
        "from rodforce.app.jsonlog import logging_config\n"
        "logging.config.dictConfig(logging_config('info'))\n"
        "logging.captureWarnings(True)\n"
        "import numpy as np\n"
        "np.array([0.0]) / np.array([0.0])\n"
        "warnings.warn('Clarabel.rs terminated with status MaxIterations', UserWarning)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    records = [json.loads(ln) for ln in lines]  # every line is one JSON object
    assert [r["logger"] for r in records] == ["py.warnings", "py.warnings"]
    assert "invalid value" in records[0]["msg"] and "MaxIterations" in records[1]["msg"]


@pytest.mark.parametrize(("host", "key", "warned"), [
    ("127.0.0.1", False, False), ("localhost", False, False), ("::1", False, False),
    ("0.0.0.0", False, True), ("10.1.2.3", False, True), ("0.0.0.0", True, False),
])
def test_an_open_port_without_a_key_is_warned_about(host, key, warned):
    assert (exposure_warning(host, key) is not None) == warned


def test_request_ids_are_sanitised_before_they_are_logged():
    with running_app(workers=1) as c:
        for rid in ("x" * 65, "a b", "id\r\nX-Evil: 1", "<script>"):
            got = c.get("/healthz", headers={"X-Request-ID": rid.encode("latin-1")})
            assert got.headers["x-request-id"] != rid
            assert len(got.headers["x-request-id"]) == 32
        assert c.get("/healthz", headers={"X-Request-ID": "ws-42.7"}).headers[
            "x-request-id"] == "ws-42.7"


def test_metrics_do_not_grow_with_probed_paths():
    with running_app(workers=1) as c:
        for i in range(50):
            c.get(f"/probe/{i}/{np.random.default_rng(i).integers(1e9)}")
        text = c.get("/metrics").text
    assert "/probe" not in text and 'route="other"' in text
