# semidae: the API server (and, with another command, a Dask worker) in one slim image.
FROM python:3.11-slim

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
COPY pyproject.toml README.md ./
COPY core ./core
COPY app ./app
COPY static ./static
# the distributed extra lets the same image run the Dask scheduler and workers
RUN pip install ".[distributed]" && rm -rf /src

RUN useradd --create-home --uid 10001 semidae \
    && mkdir -p /data /home/semidae/.cache/semidae && chown semidae:semidae /data /home/semidae/.cache /home/semidae/.cache/semidae
USER semidae
WORKDIR /home/semidae
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"

CMD ["semidae", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
