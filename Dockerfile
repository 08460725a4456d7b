# semidae: the API server (and, with another command, the Dask scheduler or a worker) in one slim image.
#
# The base. With a registry, pin it by digest so a rebuild gets the same bytes:
#   docker pull python:3.11-slim && docker inspect --format '{{index .RepoDigests 0}}' python:3.11-slim
#   docker compose build --build-arg BASE_IMAGE=python:3.11-slim@sha256:<that digest>
# (or set BASE_IMAGE in the environment of `docker compose`; e.g. a digest pinned in public
# projects: python:3.11-slim@sha256:a630a63cdb314e2d138a2fca3e375e319e8568346ffafac5b980f888630ac4f1).
# Without a registry, tests/support/stand_in.py makes a local python:3.11-slim from Debian.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SEMIDAE_DATA_DIR=/data

# a C compiler: the F-layer's simulation loop is compiled per model at first use (core/flayer/native.py)
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /src
# The dependencies first, read from pyproject.toml, in a layer of their own: a change to the
# code then rebuilds in seconds. The distributed extra lets the same image run the Dask
# scheduler and workers.
COPY pyproject.toml ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['distributed']))" > requirements.txt \
    && pip install -r requirements.txt
# The PostgreSQL driver (docker-compose.postgres.yml: SEMIDAE_DATABASE_URL), in a small layer of its
# own after the large one
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']\
['optional-dependencies']['postgres']))" > requirements-postgres.txt \
    && pip install -r requirements-postgres.txt
COPY README.md ./
COPY core ./core
COPY app ./app
COPY static ./static
RUN pip install --no-deps . && rm -rf /src

RUN useradd --create-home --uid 10001 semidae \
    && mkdir -p /data /home/semidae/.cache/semidae && chown semidae:semidae /data /home/semidae/.cache /home/semidae/.cache/semidae
USER semidae
WORKDIR /home/semidae
# No VOLUME instruction: it would give every container without a /data mount (the scheduler) an
# anonymous volume that `docker compose down` leaves behind; mount one: -v semidae-data:/data
EXPOSE 8000

# The image's default command is the API, so its own probe is the API's; docker-compose.yml gives
# the scheduler and the workers probes of their own.
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"

CMD ["semidae", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
