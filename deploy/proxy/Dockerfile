# The one port in front of the API replicas of docker-compose.postgres.yml: Debian's nginx on the
# same base as the semidae image (no image beyond python:3.11-slim; its Python runs the probe).
# Runs as www-data on port 8080; nginx.conf says how requests are spread and retried.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
RUN apt-get update \
    && apt-get install -y --no-install-recommends nginx-light \
    && rm -rf /var/lib/apt/lists/* /etc/nginx/sites-enabled/*
COPY nginx.conf /etc/semidae/nginx.conf
USER www-data
EXPOSE 8080
HEALTHCHECK --interval=5s --timeout=5s --start-period=10s --retries=3 \
    CMD python -c "import sys,urllib.request as u; sys.exit(u.urlopen('http://127.0.0.1:8080/proxy/health', timeout=4).read().strip() != b'ok')"
CMD ["nginx", "-e", "stderr", "-c", "/etc/semidae/nginx.conf", "-g", "daemon off;"]
