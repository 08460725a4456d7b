# The API, a Dask scheduler and two Dask workers; the API alone holds the data volume.
# The workers are stateless compute (issue 16): a job travels to them through the scheduler with
# its parameters, model and recordings' bytes, and its result and files come back the same way,
# so no worker mounts the data volume or any disk another service mounts (each keeps a kernel
# cache of its own: compiled F-layers, a pure cache). The PostgreSQL deployment, two API replicas
# behind one port, is docker-compose.postgres.yml.
#   docker compose up --build        then open http://localhost:8000
# Settings from the environment of `docker compose`:
#   SEMIDAE_API_TOKEN   require `Authorization: Bearer <token>` on every mutating request
#   SEMIDAE_PORT        the host port of the API (8000), bound to loopback
#   SEMIDAE_IMAGE       the image name to build and run (semidae:latest)
#   BASE_IMAGE          the build's base, e.g. python:3.11-slim@sha256:... (see Dockerfile)
# Each service has its own health check (the image's own probes the API, which only the api
# serves): the api answers /api/health with status "ok" (store writable, scheduler reachable);
# the scheduler and the workers answer Dask's /health on their HTTP port. tests/deploy checks
# this file and runs it.
x-probe: &probe
  interval: 5s
  timeout: 10s
  retries: 3
  start_period: 180s

services:
  api:
    build:
      context: .
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    image: ${SEMIDAE_IMAGE:-semidae:latest}
    ports:
      - "127.0.0.1:${SEMIDAE_PORT:-8000}:8000"
    environment:
      SEMIDAE_DASK_SCHEDULER: tcp://scheduler:8786
      SEMIDAE_API_TOKEN: ${SEMIDAE_API_TOKEN:-}
    volumes:
      - semidae-data:/data
      - semidae-cache:/home/semidae/.cache/semidae   # generated kernels and compiled F-layers
    healthcheck:
      <<: *probe
      test: ["CMD", "python", "-c", "import json,sys,urllib.request as u; sys.exit(json.load(u.urlopen('http://127.0.0.1:8000/api/health', timeout=8))['status'] != 'ok')"]
    depends_on:
      scheduler:
        condition: service_healthy
    restart: unless-stopped

  scheduler:
    image: ${SEMIDAE_IMAGE:-semidae:latest}
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    healthcheck:
      <<: *probe
      test: ["CMD", "python", "-c", "import sys,urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8787/health', timeout=8).read() != b'ok')"]
    restart: unless-stopped

  worker-1: &worker
    image: ${SEMIDAE_IMAGE:-semidae:latest}
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1",
              "--name", "worker-1", "--no-dashboard", "--dashboard-address", ":8789"]
    volumes:
      - semidae-cache-worker-1:/home/semidae/.cache/semidae   # this worker's own compiled kernels
    healthcheck:
      <<: *probe
      test: ["CMD", "python", "-c", "import sys,urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8789/health', timeout=8).read() != b'ok')"]
    depends_on:
      scheduler:
        condition: service_healthy
    restart: unless-stopped

  worker-2:
    <<: *worker
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1",
              "--name", "worker-2", "--no-dashboard", "--dashboard-address", ":8789"]
    volumes:
      - semidae-cache-worker-2:/home/semidae/.cache/semidae

volumes:
  semidae-data:
  semidae-cache:
  semidae-cache-worker-1:
  semidae-cache-worker-2:
