# syntax=docker/dockerfile:1
# rodforce service image. Build from the repository root:
#   docker build -f docker/Dockerfile -t rodforce:0.2.0 .
# The same image runs a Dask scheduler or worker for `rodforce reanalyze --scheduler`
# (docs/reanalyze.md; docker/compose.yaml, profile "dask"):
#   docker run --rm --entrypoint dask rodforce:0.2.0 worker tcp://scheduler:8786 --nthreads 1
# Every wheel is built and installed at build time; the running container fetches
# nothing (it is meant for a hospital network without internet access).

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---------------------------------------------------------------- build: wheels
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY rodforce ./rodforce
COPY app ./app
COPY solver ./solver
COPY constraints ./constraints
# The project's wheel plus a wheel for every dependency of the service, of every
# solver it lists and of reanalyze (dask.distributed, pyarrow: the image is a Dask worker
# too). Binary wheels only for the dependencies: the slim image has no compiler, and none
# should be needed.
RUN python -m pip wheel --no-deps --wheel-dir /wheels . \
 && python -m pip wheel --only-binary=:all: --wheel-dir /wheels \
        "$(ls /wheels/rodforce-*.whl)[service,solvers,scip,reanalyze]"

# ---------------------------------------------------------------- runtime
FROM ${PYTHON_IMAGE} AS runtime
LABEL org.opencontainers.image.title="rodforce" \
      org.opencontainers.image.description="Contact forces on guidewires from their centerline"
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    # one BLAS thread per solve; the service's worker processes give the parallelism
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    # `rodforce serve` solves in RODFORCE_WORKERS worker processes (unset: one per CPU
    # the container may use, its --cpus quota included); docs/service.md, "Worker processes"
    RODFORCE_WORKER_KIND=processes \
    RODFORCE_EXAMPLE_FILE=/opt/rodforce/examples/frame_known.json \
    # numba's compiled search kernels, compiled once at build time (below) into a folder
    # the service's user owns: numba needs it writable even to load them
    NUMBA_CACHE_DIR=/var/cache/rodforce/numba
# Shared libraries the solver wheels link against and slim images lack: OpenMP for
# ProxQP/HiGHS/SCIP (without it proxsuite fails to import: libgomp.so.1).
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgomp1 \
 && rm -rf /var/lib/apt/lists/*
RUN groupadd --system --gid 10001 rodforce \
 && useradd --system --uid 10001 --gid rodforce --no-create-home \
            --home-dir /nonexistent --shell /usr/sbin/nologin rodforce
# Offline install from the wheels of the build stage (bind-mounted: no copy in a layer).
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    python -m pip install --no-index --find-links=/wheels \
        "rodforce[service,solvers,scip,reanalyze]"
COPY --chown=root:root examples/frame_known.json examples/frame_unknown.json \
     /opt/rodforce/examples/
COPY --chown=root:root docker/smoke.py /opt/rodforce/smoke.py
# The exact search's kernels compiled once, as the user that runs them (about a minute).
RUN mkdir -p /var/cache/rodforce/numba && chown -R 10001:10001 /var/cache/rodforce \
 && su -s /bin/sh -c "rodforce compile" rodforce
# Build-time smoke test: one frame with every solver the service lists must be answered
# by that solver (fails the build otherwise), as the unprivileged user that runs it.
RUN cd /opt/rodforce && su -s /bin/sh -c "python smoke.py examples/frame_unknown.json" rodforce
# ... and it can serve as a Dask worker for rodforce reanalyze (the dask CLI, the task code).
RUN su -s /bin/sh -c \
    "dask worker --help > /dev/null && python -c 'import rodforce.app.reanalyze'" rodforce
USER 10001:10001
WORKDIR /opt/rodforce
EXPOSE 8000
# slim has no curl: probe with the interpreter that is there anyway
HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"]
ENTRYPOINT ["rodforce"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]
