# canest as a container. SocketCAN interfaces live in the host's network namespace: run with
#   docker run --rm --network host -v /var/lib/canest:/data canest \
#       run --config /app/config/demo-ev.toml --interface socketcan --channel can0 --out-dir /data
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY canest ./canest
COPY dbc ./dbc
COPY config ./config
RUN pip install --no-cache-dir ".[mf4]" \
    && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin canest \
    && mkdir -p /data && chown canest /data
USER canest
VOLUME ["/data"]
ENTRYPOINT ["canest"]
CMD ["--help"]
