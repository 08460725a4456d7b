# The deployment for several API servers: PostgreSQL holds every job, recording and result;
# two API replicas on it behind one port (nginx); the Dask scheduler and two stateless workers.
#   docker compose -f docker-compose.postgres.yml -p semidae-pg up --build
# then open http://localhost:8000 (the proxy). `-p` keeps it apart from docker-compose.yml's
# project (both define a scheduler and workers). Nothing here but PostgreSQL keeps state: each
# replica's /data is a local cache it can lose (app/store_pg.py), so the replicas mount no
# volume, and the workers only a kernel cache of their own.
# Settings from the environment of `docker compose` (as docker-compose.yml, plus one):
#   SEMIDAE_API_TOKEN    require `Authorization: Bearer <token>` on every mutating request
#   SEMIDAE_PORT         the host port of the proxy (8000), bound to loopback
#   SEMIDAE_PG_PASSWORD  the database password (the database is reachable only inside the
#                        project's network; set your own anyway)
#   SEMIDAE_IMAGE, SEMIDAE_PROXY_IMAGE, SEMIDAE_POSTGRES_IMAGE, BASE_IMAGE   images and base
# A job runs once whichever replica claims it (SELECT ... FOR UPDATE SKIP LOCKED); a replica
# that dies drops out of the proxy's DNS answer (deploy/proxy/nginx.conf), and its running
# jobs are marked interrupted by the other after 30 s without its heartbeat (submit them
# again). tests/deploy/test_compose_postgres.py runs this file.
x-probe: &probe
  interval: 5s
  timeout: 10s
  retries: 3
  start_period: 180s

x-api: &api
  image: ${SEMIDAE_IMAGE:-semidae:latest}
  environment: &api-env
    SEMIDAE_DATABASE_URL: postgresql://semidae:${SEMIDAE_PG_PASSWORD:-semidae}@postgres:5432/semidae
    SEMIDAE_DASK_SCHEDULER: tcp://scheduler:8786
    SEMIDAE_API_TOKEN: ${SEMIDAE_API_TOKEN:-}
  healthcheck:
    <<: *probe
    test: ["CMD", "python", "-c", "import json,sys,urllib.request as u; sys.exit(json.load(u.urlopen('http://127.0.0.1:8000/api/health', timeout=8))['status'] != 'ok')"]
  depends_on:
    postgres:
      condition: service_healthy
    scheduler:
      condition: service_healthy
  networks:
    default:
      aliases: [semidae-api]   # the name the proxy asks Docker's DNS for: every replica running
  restart: unless-stopped

services:
  proxy:
    build:
      context: deploy/proxy
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    image: ${SEMIDAE_PROXY_IMAGE:-semidae-proxy:latest}
    ports:
      - "127.0.0.1:${SEMIDAE_PORT:-8000}:8080"
    healthcheck:
      <<: *probe
      test: ["CMD", "python", "-c", "import sys,urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8080/proxy/health', timeout=8).read().strip() != b'ok')"]
    depends_on:
      api-1:
        condition: service_healthy
      api-2:
        condition: service_healthy
    restart: unless-stopped

  api-1:
    <<: *api
    build:
      context: .
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    environment:
      <<: *api-env
      SEMIDAE_SERVER_ID: api-1

  api-2:
    <<: *api
    environment:
      <<: *api-env
      SEMIDAE_SERVER_ID: api-2

  postgres:
    build:
      context: deploy/postgres
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    image: ${SEMIDAE_POSTGRES_IMAGE:-semidae-postgres:latest}
    environment:
      POSTGRES_USER: semidae
      POSTGRES_DB: semidae
      POSTGRES_PASSWORD: ${SEMIDAE_PG_PASSWORD:-semidae}
    volumes:
      - semidae-pg:/var/lib/postgresql/data
    healthcheck:
      <<: *probe
      test: ["CMD", "pg_isready", "-q", "-h", "127.0.0.1", "-p", "5432", "-U", "semidae", "-d", "semidae"]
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
  semidae-pg:
  semidae-cache-worker-1:
  semidae-cache-worker-2:
