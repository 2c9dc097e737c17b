# CPU image of the DroneDAR ranging service.
#   docker build -f deploy/docker/Dockerfile -t dronedar:cpu .
#   docker run -p 50051:50051 -p 9090:9090 dronedar:cpu
# Override the model by mounting a file and setting DRONEDAR_MODEL__PATH, or
# the whole config by mounting /etc/dronedar/server.toml.
# `bash scripts/check-dockerfiles.sh` (CI) checks this file without a Docker
# engine: COPY sources exist, every workspace member reaches the cargo steps.

FROM rust:1.95-bookworm AS chef
# hadolint ignore=DL3008
RUN apt-get update && apt-get install -y --no-install-recommends python3-pip nasm && rm -rf /var/lib/apt/lists/*
RUN cargo install cargo-chef --locked --version 0.1.78
WORKDIR /src

# Dependency layer, cargo-chef: the recipe holds every workspace member's
# manifest and targets (read from the whole context, so a member added to
# Cargo.toml needs no edit here) and changes only when a manifest or
# Cargo.lock does; source edits do not rebuild the dependency graph.
FROM chef AS planner
COPY . .
RUN cargo chef prepare --recipe-path recipe.json

FROM chef AS build
COPY --from=planner /src/recipe.json recipe.json
RUN cargo chef cook --release --locked -p dronedar-server --bin dronedar-server --recipe-path recipe.json
COPY . .
RUN bash deploy/stage-rootfs.sh /rootfs --variant cpu

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --no-create-home --shell /usr/sbin/nologin dronedar
COPY --from=build /rootfs/ /
ENV ORT_DYLIB_PATH=/opt/onnxruntime/lib/libonnxruntime.so.1.31.1
ENV DRONEDAR_CONFIG=/etc/dronedar/server.toml
USER 10001
EXPOSE 50051 9090
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
  CMD ["/usr/local/bin/dronedar-server", "health"]
ENTRYPOINT ["/usr/local/bin/dronedar-server"]
