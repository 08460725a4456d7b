#!/bin/sh
# Start PostgreSQL on $PGDATA, creating the cluster on the first start of a fresh volume:
# superuser $POSTGRES_USER with password $POSTGRES_PASSWORD (scram-sha-256 over the network,
# never trust), one database $POSTGRES_DB. Later starts reuse the cluster as it is.
set -eu
: "${POSTGRES_USER:=semidae}" "${POSTGRES_DB:=semidae}"
if [ -z "${POSTGRES_PASSWORD:-}" ]; then
  echo "semidae-postgres: set POSTGRES_PASSWORD" >&2
  exit 2
fi
if [ ! -s "$PGDATA/PG_VERSION" ]; then
  pwfile=$(mktemp)
  printf '%s\n' "$POSTGRES_PASSWORD" > "$pwfile"
  initdb -D "$PGDATA" -U "$POSTGRES_USER" --pwfile="$pwfile" -E UTF8 \
    --auth-local=scram-sha-256 --auth-host=scram-sha-256 >/dev/null
  rm -f "$pwfile"
  echo "host all all all scram-sha-256" >> "$PGDATA/pg_hba.conf"
  echo "CREATE DATABASE \"$POSTGRES_DB\"" | postgres --single -D "$PGDATA" postgres >/dev/null
  echo "semidae-postgres: created the cluster in $PGDATA (database $POSTGRES_DB, user $POSTGRES_USER)"
fi
exec postgres -D "$PGDATA" -c listen_addresses='*' -c unix_socket_directories=/run/postgresql
