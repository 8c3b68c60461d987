# piezo-lab, headless in sim mode: the instrument served on port 8080.
# Build from the repository root:  docker build -f docker/Dockerfile -t piezo-lab .
FROM rust:1 AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY control control
COPY server server
COPY web web
COPY static static
RUN cargo build --release --locked -p piezo-lab

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home /data piezo \
    && mkdir -p /data && chown piezo /data
COPY --from=build /src/target/release/piezo-lab /usr/local/bin/piezo-lab
USER piezo
VOLUME /data
EXPOSE 8080
# The token comes from the environment (PIEZO_LAB_TOKEN): a non-loopback bind needs one.
# This exact command is exercised by server/tests/web_docker.rs.
CMD ["piezo-lab", "serve", "--bind", "0.0.0.0:8080", "--data-dir", "/data"]
