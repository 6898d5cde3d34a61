# scancov: build with the toolchain this repository is tested with, run on slim Debian as a
# non-root user with the ONNX Runtime library and the shipped models. The steps are scripts
# (docker/build.sh, docker/entrypoint.sh) that tests/docker.rs runs without a Docker engine.
#
#   docker build -f docker/Dockerfile -t scancov .
#   docker run -p 50051:50051 -p 8080:8080 -v $PWD/keys.txt:/etc/scancov/keys.txt:ro \
#     -e SCANCOV_API_KEYS=/etc/scancov/keys.txt -v $PWD/data:/data:ro scancov

FROM rust:1.95-slim-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends make python3 python3-pip ca-certificates \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN docker/build.sh /stage

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends curl ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/scancov --shell /usr/sbin/nologin scancov \
 && mkdir -p /var/lib/scancov /data \
 && chown scancov:scancov /var/lib/scancov
COPY --from=build /stage /opt/scancov
USER scancov
EXPOSE 50051 8080
VOLUME ["/var/lib/scancov"]
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s \
  CMD curl -fsS http://127.0.0.1:8080/readyz || curl -fsSk https://127.0.0.1:8080/readyz || exit 1
ENTRYPOINT ["/opt/scancov/bin/entrypoint.sh"]
