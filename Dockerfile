# canest as a container. SocketCAN interfaces live in the host's network namespace, so the
# container must share it (--network host); the interfaces are set up on the host:
#   docker build -t canest .
#   docker run --rm --network host -v /var/lib/canest:/data canest \
#       run --config /app/config/demo-ev.toml --interface socketcan --channel can0 --out-dir /data/logs \
#           --state /data/params.json
#   docker run --rm -v /var/lib/canest:/data canest status --dir /data/logs
# docker stop sends SIGTERM: canest flushes the MCAP, saves learned parameters and exits 0.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY canest ./canest
COPY dbc ./dbc
COPY config ./config
# the local source tree is installed (its dependencies are bounded in pyproject.toml)
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[mf4]" \
    && groupadd --system --gid 10001 canest \
    && useradd --system --uid 10001 --gid canest --home-dir /data --shell /usr/sbin/nologin canest \
    && mkdir -p /data && chown 10001:10001 /data
# numba compiles the estimator kernels once, into the image (about a minute): a container loads
# them from this cache at start instead (docs/architecture.md#kernels; a host of another CPU
# model compiles them again on its first start)
ENV NUMBA_CACHE_DIR=/opt/canest-numba
RUN python -c "from canest.config import load_config; from canest.estimators.chain import compile_kernels; compile_kernels(load_config('/app/config/demo-ev.toml'))" \
    && chown -R 10001:10001 /opt/canest-numba
# numeric, so the host resolves it (files in the /data volume belong to uid 10001)
USER 10001:10001
VOLUME ["/data"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["canest"]
CMD ["--help"]
