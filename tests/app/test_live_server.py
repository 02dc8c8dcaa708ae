"""A real uvicorn server, started with the Docker image's entry command and environment.

No Docker engine runs here, so the image's ``ENTRYPOINT``/``CMD``, ``ENV`` and
``HEALTHCHECK`` are read from ``docker/Dockerfile`` and run directly (on a free port).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests.helpers import EXAMPLES, free_port, image_env, live_server, runtime_stage

pytestmark = pytest.mark.slow  # long: live servers, fuzzing, SCIP

KEY = "live-test-key"


def entry_argv() -> list[str]:
    stage = dict(runtime_stage())
    return json.loads(stage["ENTRYPOINT"]) + json.loads(stage["CMD"])


def healthcheck_argv() -> list[str]:
    rest = dict(runtime_stage())["HEALTHCHECK"]
    return json.loads(rest[rest.index("CMD") + 3:].strip())


def _get(port: int, path: str, key: str | None = None, timeout: float = 10):
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}")
    if key:
        req.add_header("X-API-Key", key)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _post(port: int, path: str, body: bytes, key: str | None = KEY):
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=body, method="POST",
                                 headers={"Content-Type": "application/json"})
    if key:
        req.add_header("X-API-Key", key)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _entry_argv(port: int) -> list[str]:
    """The image's entry command on ``port``, through the venv's console script."""
    argv = entry_argv()
    argv[argv.index("--port") + 1] = str(port)
    argv[0] = str(Path(sys.executable).parent / argv[0])
    return argv


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    logs = tmp_path_factory.mktemp("logs")
    cwd = tmp_path_factory.mktemp("cwd")  # must stay empty: nothing is written to disk
    env = {**os.environ, **image_env(), "RODFORCE_EXAMPLE_FILE": str(EXAMPLES /
                                                                       "frame_known.json"),
           "RODFORCE_API_KEY": KEY, "RODFORCE_WORKERS": "2", "PYTHONDONTWRITEBYTECODE": "1",
           "MPLCONFIGDIR": str(logs / "mpl")}
    # As the image's build does: the kernels compiled into the image's NUMBA_CACHE_DIR
    # first, so that the server's processes load them instead of each compiling them
    # while the readiness wait runs (a fresh checkout's cache there is cold).
    subprocess.run([str(Path(sys.executable).parent / "rodforce"), "compile"], env=env,
                   cwd=cwd, check=True, timeout=900, capture_output=True)
    with live_server(_entry_argv, env, cwd, logs) as srv:
        assert _get(srv.port, "/readyz", timeout=5)[0] == 200, \
            (logs / "stderr").read_text()[-3000:]
        yield SimpleNamespace(port=srv.port, proc=srv.proc, logs=logs, cwd=cwd, argv=srv.argv)


def test_image_runs_the_documented_entry_command():
    assert entry_argv() == ["rodforce", "serve", "--host", "0.0.0.0", "--port", "8000"]
    env = image_env()
    assert {env[v] for v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")} \
        == {"1"}


def test_image_healthcheck_passes_on_a_live_server_and_fails_without(server):
    argv = [a.replace(":8000/", f":{server.port}/") for a in healthcheck_argv()]
    assert subprocess.run(argv, timeout=10).returncode == 0
    dead = [a.replace(":8000/", f":{free_port()}/") for a in healthcheck_argv()]
    assert subprocess.run(dead, timeout=10, capture_output=True).returncode != 0


def test_banner_curl_line_works_as_written(server):
    banner = (server.logs / "stdout").read_text()
    base = f"http://127.0.0.1:{server.port}"
    assert f"{base}/docs" in banner
    curl = next(line.strip() for line in banner.splitlines() if line.strip().startswith("curl"))
    assert "$RODFORCE_API_KEY" in curl
    run = subprocess.run(["bash", "-c", curl], capture_output=True, timeout=60,
                         env={**os.environ, "RODFORCE_API_KEY": KEY})
    reply = json.loads(run.stdout)
    assert len(reply["forces"]) == 2 and reply["solver"]["method"] == "known"


def test_auth_and_open_paths_over_http(server):
    assert _get(server.port, "/v1/example")[0] == 401
    assert _get(server.port, "/v1/example", key="nope")[0] == 401
    assert _get(server.port, "/v1/example", key=KEY)[0] == 200
    for path in ("/healthz", "/readyz", "/metrics", "/openapi.json"):
        assert _get(server.port, path)[0] == 200, path


def _raw(port: int, head: bytes, chunks=(), read_timeout: float = 10) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=read_timeout) as s:
        s.sendall(head)
        try:
            for c in chunks:
                s.sendall(c)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed while we were still sending
        data = b""
        try:
            while b"\r\n\r\n" not in data:
                part = s.recv(65536)
                if not part:
                    break
                data += part
        except ConnectionResetError:
            pass
        return data


def _headers(port: int, extra: str) -> bytes:
    return (f"POST /v1/estimate HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-API-Key: {KEY}\r\n"
            f"Content-Type: application/json\r\n{extra}\r\n").encode()


def test_declared_oversize_body_is_refused_before_it_is_sent(server):
    t0 = time.monotonic()
    reply = _raw(server.port, _headers(server.port, "Content-Length: 50000000\r\n"))
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]
    assert time.monotonic() - t0 < 30  # refused on the header, not after 50 MB


def test_streamed_oversize_body_is_counted_and_refused(server):
    chunk = b"[" + b"1," * 32000 + b"1]"

    def chunks():
        for _ in range(200):  # ~13 MB in total, never announced
            yield f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n"
        yield b"0\r\n\r\n"

    reply = _raw(server.port, _headers(server.port, "Transfer-Encoding: chunked\r\n"), chunks())
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]


def test_concurrent_frames_are_all_answered(server):
    body = (EXAMPLES / "frame_known.json").read_bytes()
    with ThreadPoolExecutor(6) as ex:
        replies = list(ex.map(lambda _: _post(server.port, "/v1/estimate", body), range(6)))
    for status, reply in replies:
        assert status in (200, 503), reply
        if status == 200:
            assert len(reply["forces"]) == 2
    assert sum(s == 200 for s, _ in replies) >= 2


def test_bad_input_over_http_is_422(server):
    status, reply = _post(server.port, "/v1/estimate", b'{"centerline": {"points": [[0, NaN]]}}')
    assert status == 422
    assert any(e["field"].startswith("centerline.points") for e in reply["errors"]), reply
    status, reply = _post(server.port, "/v1/simulate",
                          json.dumps({"loads": [{"s_mm": 20, "normal_mN": 30}],
                                      "n_nodes": 11}).encode())
    assert status == 200 and reply["converged"] is True


def test_logs_are_json_lines_without_coordinates(server):
    lines = [ln for ln in (server.logs / "stderr").read_text().splitlines() if ln.strip()]
    records = [json.loads(ln) for ln in lines]  # every line is one JSON object
    est = [r for r in records if r.get("msg") == "request" and r.get("path") == "/v1/estimate"
           and r.get("status") == 200]
    assert est and all(re.fullmatch(r"[0-9a-f]{32}", r["request_id"]) for r in est)
    assert all(r["nodes"] == 532 and r["duration_ms"] > 0 for r in est)
    points = json.loads((EXAMPLES / "frame_known.json").read_text())["centerline"]["points"]
    text = "\n".join(lines)
    assert not [p for p in points[:100] if json.dumps(p[0]) in text]


def test_nothing_is_written_to_the_working_directory(server):
    assert list(server.cwd.iterdir()) == []


def test_sigterm_stops_the_server_cleanly(server):
    server.proc.terminate()
    # uvicorn shuts down gracefully, then re-raises the signal it caught.
    assert server.proc.wait(15) in (0, -signal.SIGTERM)
    assert "Application shutdown complete." in (server.logs / "stderr").read_text()
