# CPU image of the DroneDAR ranging service.
#   docker build -f deploy/docker/Dockerfile -t dronedar:cpu .
#   docker run -p 50051:50051 -p 9090:9090 dronedar:cpu
# Override the model by mounting a file and setting DRONEDAR_MODEL__PATH, or
# the whole config by mounting /etc/dronedar/server.toml.

FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3-pip && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# Dependency layer: manifests and build scripts only, with stub sources, so
# source edits do not rebuild the dependency graph.
COPY Cargo.toml Cargo.lock build.rs ./
COPY core/Cargo.toml core/build.rs core/
COPY trainer/Cargo.toml trainer/
COPY proto proto
RUN mkdir -p src/bin core/src trainer/src examples \
 && echo 'fn main() {}' > src/main.rs && echo 'fn main() {}' > src/bin/dronedar-client.rs \
 && echo 'fn main() {}' > examples/pinhole_model.rs && touch src/lib.rs core/src/lib.rs \
 && echo 'fn main() {}' > trainer/src/main.rs && touch trainer/src/lib.rs \
 && cargo build --release --locked -p dronedar-server --bin dronedar-server || true
COPY . .
RUN touch src/main.rs src/lib.rs core/src/lib.rs \
 && bash deploy/stage-rootfs.sh /rootfs --variant cpu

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
