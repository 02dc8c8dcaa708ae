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
      RODFORCE_WORKERS: ${RODFORCE_WORKERS:-2}
      RODFORCE_QUEUE_SIZE: ${RODFORCE_QUEUE_SIZE:-4}
      RODFORCE_MAX_BODY_MB: ${RODFORCE_MAX_BODY_MB:-5}
      RODFORCE_MAX_TIME_LIMIT_MS: ${RODFORCE_MAX_TIME_LIMIT_MS:-5000}
      RODFORCE_LOG_LEVEL: ${RODFORCE_LOG_LEVEL:-info}
      FORWARDED_ALLOW_IPS: ${FORWARDED_ALLOW_IPS:-127.0.0.1}  # the proxy's address
    read_only: true
    tmpfs:
      - /tmp:size=64m,mode=1777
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
