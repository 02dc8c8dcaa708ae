# docker compose -f docker/compose.yaml up -d
# One replica of the service; put the hospital's TLS proxy in front of port 8000.
name: rodforce

services:
  rodforce:
    image: rodforce:0.2.0
    build:
      context: ..
      dockerfile: docker/Dockerfile
    ports:
      - "127.0.0.1:8000:8000"  # publish only to the proxy host; change to suit the site
    environment:
      RODFORCE_API_KEY: ${RODFORCE_API_KEY:-}  # set it: /v1/* then requires X-API-Key
      # Worker processes; empty: one per CPU of the limit below (deploy.resources.cpus).
      RODFORCE_WORKERS: ${RODFORCE_WORKERS:-}
      RODFORCE_QUEUE_SIZE: ${RODFORCE_QUEUE_SIZE:-}  # empty: 2 x workers
      RODFORCE_MAX_BODY_MB: ${RODFORCE_MAX_BODY_MB:-5}
      RODFORCE_MAX_TIME_LIMIT_MS: ${RODFORCE_MAX_TIME_LIMIT_MS:-5000}
      RODFORCE_LOG_LEVEL: ${RODFORCE_LOG_LEVEL:-info}
      FORWARDED_ALLOW_IPS: ${FORWARDED_ALLOW_IPS:-127.0.0.1}  # the proxy's address
    read_only: true
    tmpfs:
      - /tmp:size=64m,mode=1777
    volumes:
      # The search's compiled kernels (built into the image there): numba needs the folder
      # writable to load them; a new named volume starts as the image's copy.
      - numba-cache:/var/cache/rodforce
    security_opt:
      - no-new-privileges:true
    cap_drop:
      - ALL
    user: "10001:10001"
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status == 200 else 1)"]
      interval: 15s
      timeout: 3s
      start_period: 30s
      retries: 3
    deploy:
      resources:
        limits:
          cpus: "2"
          memory: 2g

  # A Dask cluster of this image for `rodforce reanalyze --scheduler tcp://HOST:8786`
  # (docs/reanalyze.md). Not started by a plain `up`; start it with its profile:
  #   docker compose -f docker/compose.yaml --profile dask up -d --scale worker=3
  # Dask has no authentication: whoever reaches port 8786 can run code on the workers.
  # Keep it on the cluster's private network (or configure Dask's TLS).
  scheduler:
    image: rodforce:0.2.0
    profiles: ["dask"]
    entrypoint: ["dask"]
    command: ["scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    ports:
      - "127.0.0.1:8786:8786"  # the reanalyze client; publish on the private network
    read_only: true
    tmpfs:
      - /tmp:size=64m,mode=1777
    security_opt:
      - no-new-privileges:true
    cap_drop:
      - ALL
    user: "10001:10001"
    restart: unless-stopped
    healthcheck:  # the image's own probes the HTTP service, which is not running here
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 2).close()"]
      interval: 15s
      timeout: 3s
      start_period: 20s
      retries: 3

  # Each container: DASK_PROCESSES single-threaded worker processes (one per core it
  # may use; the image sets one BLAS thread), restarted by their nanny if they die.
  worker:
    image: rodforce:0.2.0
    profiles: ["dask"]
    entrypoint: ["dask"]
    command: ["worker", "tcp://scheduler:8786", "--nworkers", "${DASK_PROCESSES:-2}",
              "--nthreads", "1", "--local-directory", "/tmp/dask", "--no-dashboard"]
    depends_on:
      - scheduler
    read_only: true
    tmpfs:
      - /tmp:size=512m,mode=1777
    security_opt:
      - no-new-privileges:true
    cap_drop:
      - ALL
    user: "10001:10001"
    restart: unless-stopped
    healthcheck:
      disable: true  # the image's probes the HTTP service; the nanny watches the workers
    deploy:
      resources:
        limits:
          cpus: "${DASK_PROCESSES:-2}"
          memory: 4g

volumes:
  numba-cache:
