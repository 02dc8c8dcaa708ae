"""Service settings, read from ``RODFORCE_*`` environment variables.

A plain frozen dataclass (no extra dependency). Every variable is optional; a value
that does not parse stops start-up with a message naming the variable, so a typo in
a deployment manifest is caught before the first frame arrives.

=================================  ======================  ========================================
variable                           default                 meaning
=================================  ======================  ========================================
RODFORCE_API_KEY                   (unset: no auth)        ``X-API-Key`` required on ``/v1/*``;
                                                           letters, digits and ``-._~`` only
RODFORCE_CORS_ORIGINS              (unset: CORS off)       comma-separated allowed origins
RODFORCE_MAX_BODY_MB               5                       request body limit (413 above it)
RODFORCE_MAX_NODES                 4000                    centerline points per frame / sim nodes
RODFORCE_MAX_GRID_CANDIDATES       1000                    contact grid candidates per frame
RODFORCE_MAX_BATCH_FRAMES          500                     frames per batch request
RODFORCE_MAX_LOADS                 10                      loads per simulate request
RODFORCE_WORKERS                   CPU cores (affinity,    solver workers: solves at once
                                   cgroup CPU quota)
RODFORCE_WORKER_KIND               processes               ``processes``: estimates, batches and
                                                           sequences solve in one worker process
                                                           per worker; ``threads``: every solve
                                                           on a thread of the one process (see
                                                           below; ``Settings()`` in code: threads)
RODFORCE_QUEUE_SIZE                2 x workers             solves waiting for a worker (503 above)
RODFORCE_ADMISSION_WAIT_MS         250                     a solve finding every slot taken waits
                                                           this long for one before its 503
                                                           (0: at once; app.admission)
RODFORCE_MAX_TIME_LIMIT_MS         5000                    cap (and default) of ``time_limit_ms``
RODFORCE_RETRY_AFTER_S             1                       ``Retry-After`` sent with a 503
RODFORCE_LOG_LEVEL                 info                    debug, info, warning, error
RODFORCE_EXAMPLE_FILE              the packaged            request served by ``GET /v1/example``
                                   frame_known.json
RODFORCE_STREAM_IDLE_S             60                      ``/v1/stream`` closed after this many s
                                                           without a message
RODFORCE_STREAM_MAX_MESSAGE_BYTES  the body limit          largest ``/v1/stream`` message (bytes)
RODFORCE_STREAM_MAX_FRAMES         100000                  frames per ``/v1/stream`` connection
RODFORCE_MAX_STREAMS               64                      ``/v1/stream`` connections open at once
                                                           (the whole service; 1013 above it)
=================================  ======================  ========================================

Worker kinds: with ``processes`` the ``/v1/estimate``, ``/v1/estimate/batch`` and
``/v1/estimate/sequence`` solves run in ``RODFORCE_WORKERS`` worker processes
(:mod:`rodforce.app.worker`), so that N workers use N cores; streams, calibration and
simulation stay on threads of the main process. Both kinds admit at most ``workers +
queue size`` solves for the whole service. Settings read from the environment (``rodforce
serve``, the image, ``uvicorn --factory``) default to ``processes``; a ``Settings`` built
in code (the tests, an embedding application, the command line's one-off solves) defaults
to ``threads``, so that nothing is spawned unless asked for.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

PREFIX = "RODFORCE_"
# The packaged copy of examples/frame_known.json (the first built-in example), so that an
# installed wheel has it too.
DEFAULT_EXAMPLE = Path(__file__).resolve().parent / "viewer" / "examples" / "frame_known.json"
LOG_LEVELS = ("debug", "info", "warning", "error")
WORKER_KINDS = ("processes", "threads")
# What an API key may contain: a browser sends it as the WebSocket subprotocol
# ``key.<API key>`` (it cannot set ``X-API-Key`` on a WebSocket), and a subprotocol must be
# an HTTP token; these characters are tokens everywhere, and safe in a header and a URL.
API_KEY_RE = re.compile(r"[A-Za-z0-9._~-]+")


# Where a container's CPU quota is (cgroup v2, then v1): ``docker run --cpus 2`` on a
# 64-core host leaves the affinity at 64 cores and sets the quota to 2.
_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")
_CFS = (Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us"), Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us"))


def cpu_quota(cpu_max: Path = _CPU_MAX, cfs: tuple[Path, Path] = _CFS) -> float | None:
    """The CPUs the cgroup quota allows (``cpu.max`` or ``cpu.cfs_quota_us``), or None
    when there is no quota or it cannot be read."""
    try:
        quota, period = cpu_max.read_text().split()[:2]
    except (OSError, ValueError):
        try:
            quota, period = (f.read_text().strip() for f in cfs)
        except (OSError, ValueError):
            return None
    try:
        q, p = float(quota), float(period)
    except ValueError:  # "max": no quota
        return None
    return q / p if q > 0 and p > 0 else None


def available_cores() -> int:
    """The cores this process may run on: its CPU affinity, capped by a cgroup CPU
    quota (rounded up), at least 1.

    A worker process per core is the default, and each costs memory: counting a 64-core
    host's cores in a container limited to 2 CPUs would start 64 of them.
    """
    try:
        cores = max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        cores = max(os.cpu_count() or 1, 1)
    quota = cpu_quota()
    if quota is not None:
        cores = min(cores, max(math.ceil(quota), 1))
    return cores


@dataclass(frozen=True)
class Settings:
    """Service configuration; see the module docstring for the variables."""

    api_key: str | None = None
    cors_origins: tuple[str, ...] = ()
    max_body_mb: float = 5.0
    max_nodes: int = 4000
    max_grid_candidates: int = 1000
    max_batch_frames: int = 500
    max_loads: int = 10
    workers: int = field(default_factory=available_cores)
    # Threads unless asked for (see the module docstring); from_env defaults to processes.
    worker_kind: str = "threads"
    queue_size: int | None = None  # None: 2 x workers
    admission_wait_ms: float = 250.0
    max_time_limit_ms: float = 5000.0
    retry_after_s: int = 1
    log_level: str = "info"
    example_file: Path = DEFAULT_EXAMPLE
    stream_idle_s: float = 60.0
    stream_max_message_bytes: int | None = None  # None: max_body_bytes
    stream_max_frames: int = 100_000
    max_streams: int = 64

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"{PREFIX}{name.upper()}: {why}")

        if not self.max_body_mb > 0:
            raise bad("max_body_mb", "must be > 0")
        for name in ("max_nodes", "max_grid_candidates", "max_batch_frames", "max_loads",
                     "workers"):
            if getattr(self, name) < 1:
                raise bad(name, "must be >= 1")
        if self.queue_size is not None and self.queue_size < 0:
            raise bad("queue_size", "must be >= 0")
        if not self.admission_wait_ms >= 0:
            raise bad("admission_wait_ms", "must be >= 0")
        if not self.max_time_limit_ms > 0:
            raise bad("max_time_limit_ms", "must be > 0")
        if self.retry_after_s < 0:
            raise bad("retry_after_s", "must be >= 0")
        if not self.stream_idle_s > 0:
            raise bad("stream_idle_s", "must be > 0")
        if self.stream_max_message_bytes is not None and self.stream_max_message_bytes < 1:
            raise bad("stream_max_message_bytes", "must be >= 1")
        if self.stream_max_frames < 1:
            raise bad("stream_max_frames", "must be >= 1")
        if self.max_streams < 1:
            raise bad("max_streams", "must be >= 1")
        if self.worker_kind not in WORKER_KINDS:
            raise bad("worker_kind", f"must be one of {', '.join(WORKER_KINDS)}, got "
                      f"{self.worker_kind!r}")
        if self.log_level not in LOG_LEVELS:
            raise bad("log_level", f"must be one of {', '.join(LOG_LEVELS)}")
        if self.api_key is not None and not self.api_key:
            object.__setattr__(self, "api_key", None)
        if self.api_key is not None and not API_KEY_RE.fullmatch(self.api_key):
            # Where, not what: the message must not disclose any part of the key.
            at = next(i for i, c in enumerate(self.api_key) if not API_KEY_RE.fullmatch(c))
            raise bad("api_key", f"may contain only letters, digits and - . _ ~ (character "
                      f"{at + 1} of {len(self.api_key)} is none of them): a browser sends "
                      "the key as a WebSocket subprotocol, which allows no other characters")

    @property
    def max_body_bytes(self) -> int:
        return int(self.max_body_mb * 1024 * 1024)

    @property
    def stream_message_limit(self) -> int:
        """Largest ``/v1/stream`` message (bytes): its setting, else the body limit."""
        v = self.stream_max_message_bytes
        return self.max_body_bytes if v is None else v

    @property
    def queue_capacity(self) -> int:
        """Solves allowed to wait for a worker."""
        return 2 * self.workers if self.queue_size is None else self.queue_size

    @property
    def admission_waiters(self) -> int:
        """Solve requests allowed to wait for a slot at once (app.admission): four per
        slot, so the bodies they hold stay a bounded multiple of the queue's."""
        return 4 * (self.workers + self.queue_capacity)

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides) -> Settings:
        """Settings from ``RODFORCE_*`` variables of ``env`` (default ``os.environ``).

        Keyword ``overrides`` win over the environment (the CLI's ``--workers``). Unlike
        ``Settings()``, ``worker_kind`` defaults to ``processes``: this is how a deployed
        service reads its settings.

        Raises
        ------
        ValueError
            Naming the variable whose value does not parse or is out of range.
        """
        env = os.environ if env is None else env
        kw: dict = {}

        def get(name: str) -> str | None:
            v = env.get(PREFIX + name.upper())
            return None if v is None or v.strip() == "" else v.strip()

        def num(name: str, typ: type) -> None:
            v = get(name)
            if v is None:
                return
            try:
                kw[name] = typ(v)
            except ValueError:
                kind = "an integer" if typ is int else "a number"
                raise ValueError(f"{PREFIX}{name.upper()}: must be {kind}, got {v!r}") from None

        for name in ("max_nodes", "max_grid_candidates", "max_batch_frames", "max_loads",
                     "workers", "queue_size", "retry_after_s", "stream_max_message_bytes",
                     "stream_max_frames", "max_streams"):
            num(name, int)
        for name in ("max_body_mb", "admission_wait_ms", "max_time_limit_ms", "stream_idle_s"):
            num(name, float)
        if (v := env.get(PREFIX + "API_KEY")) is not None:
            kw["api_key"] = v  # not stripped: the key is compared byte for byte
        if (v := get("cors_origins")) is not None:
            kw["cors_origins"] = tuple(o.strip() for o in v.split(",") if o.strip())
        if (v := get("log_level")) is not None:
            kw["log_level"] = v.lower()
        if (v := get("example_file")) is not None:
            kw["example_file"] = Path(v)
        kw["worker_kind"] = (get("worker_kind") or "processes").lower()
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kw)
