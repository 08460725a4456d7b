# PostgreSQL for docker-compose.postgres.yml: Debian's server on the same base as the semidae
# image, so the deployment needs no image beyond python:3.11-slim (pull it, pinned by digest as
# the main Dockerfile says, or make the local stand-in: python -m tests.support.stand_in).
# With a registry, the official postgres image serves as well (POSTGRES_USER/_PASSWORD/_DB and
# PGDATA mean the same there).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# Debian's packaging would make a cluster of its own at install time: told not to
RUN mkdir -p /etc/postgresql-common \
    && printf 'create_main_cluster = false\n' > /etc/postgresql-common/createcluster.conf \
    && apt-get update \
    && apt-get install -y --no-install-recommends postgresql \
    && rm -rf /var/lib/apt/lists/* \
    && ln -s "$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)" /usr/local/lib/postgresql-bin \
    && mkdir -p /var/lib/postgresql/data /run/postgresql \
    && chown postgres:postgres /var/lib/postgresql/data /run/postgresql \
    && chmod 700 /var/lib/postgresql/data

ENV PATH=/usr/local/lib/postgresql-bin:$PATH \
    PGDATA=/var/lib/postgresql/data
COPY entrypoint.sh /usr/local/bin/semidae-postgres
USER postgres
EXPOSE 5432
HEALTHCHECK --interval=5s --timeout=5s --start-period=30s --retries=3 \
    CMD pg_isready -q -h 127.0.0.1 -p 5432 -U "$POSTGRES_USER" -d "$POSTGRES_DB"
CMD ["semidae-postgres"]
