"""``rodforce serve``: run the app under uvicorn and say where to look."""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy is imported (see app.main)

import sys  # noqa: E402


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "", "::"):
        return "127.0.0.1"  # where a user on this machine can reach a wildcard bind
    return f"[{host}]" if ":" in host else host


def banner(host: str, port: int, workers: int, queue: int, api_key: bool) -> str:
    """The start-up text: the landing page, viewer and docs URLs, and a curl line that runs
    the built-in example."""
    base = f"http://{_url_host(host)}:{port}"
    key = ' -H "X-API-Key: $RODFORCE_API_KEY"' if api_key else ""
    curl = (
        f"curl -s{key} {base}/v1/example | curl -s{key} -H 'Content-Type: application/json' "
        f"--data-binary @- {base}/v1/estimate"
    )
    return "\n".join([
        f"rodforce: serving on {base} (solver workers: {workers}, queue: {queue})",
        f"  start here: {base}/  (the viewer: {base}/viewer, with built-in examples)",
        f"  API docs:   {base}/docs",
        f"  readiness:  {base}/readyz  (ready once the solvers are warmed, a few seconds)",
        "  try it:",
        f"    {curl}",
        "",
    ])


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def exposure_warning(host: str, api_key_set: bool) -> str | None:
    """A warning for a server reachable beyond this machine without an API key."""
    if api_key_set or host in LOOPBACK or host.startswith("127."):
        return None
    return (f"warning: RODFORCE_API_KEY is not set and the server listens on {host}: "
            "anyone who can reach the port can use /v1/*; set the key (see "
            "docs/reliability.md, 'Threat model')")


def serve(host: str = "127.0.0.1", port: int = 8000, workers: int | None = None) -> None:
    """Start the HTTP service (blocks until stopped).

    Parameters
    ----------
    host, port : where to listen.
    workers : int, optional
        Solver workers; default ``RODFORCE_WORKERS`` or the number of cores. Each is a
        worker process unless ``RODFORCE_WORKER_KIND=threads``.
    """
    import logging.config

    import uvicorn

    from rodforce.app.jsonlog import logging_config
    from rodforce.app.settings import Settings

    try:
        settings = Settings.from_env(workers=workers)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    # JSON logging before anything imports the solvers: an import-time warning (CVXPY
    # reports a solver whose shared library is missing) must be a JSON line too.
    logging.config.dictConfig(logging_config(settings.log_level))
    logging.captureWarnings(True)
    from rodforce.app.main import create_app

    app = create_app(settings)
    print(banner(host, port, settings.workers, settings.queue_capacity,
                 settings.api_key is not None), flush=True)
    if (warn := exposure_warning(host, settings.api_key is not None)) is not None:
        from rodforce.app.jsonlog import get_logger

        get_logger().warning(warn, extra={"host": host})
    uvicorn.run(
        app,
        host=host,
        port=port,
        log_config=logging_config(settings.log_level),
        access_log=False,  # the service logs its own request lines (with request ids)
        server_header=False,
        timeout_graceful_shutdown=10,
    )
