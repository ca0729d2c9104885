# rigidity: the HTTP service (`rigidity serve`) in a container.
#
#   docker build -t rigidity .
#   docker run -p 8080:8080 -v rigidity-data:/data rigidity
#
# NOTE: no Docker engine was available where this file was written; it has not been built.
# It is kept simple: a multi-stage build on the official Rust image, a Debian slim runtime
# with curl for the health check, a non-root user, the database on a volume.

FROM rust:1-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY benches ./benches
COPY migrations ./migrations
COPY web ./web
RUN cargo build --release --locked --bin rigidity

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin rigidity \
    && mkdir -p /data && chown rigidity:rigidity /data
COPY --from=build /src/target/release/rigidity /usr/local/bin/rigidity
USER rigidity
WORKDIR /data
VOLUME ["/data"]
ENV RIGIDITY_BIND=0.0.0.0:8080 \
    RIGIDITY_DATABASE=/data/rigidity.sqlite3
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["rigidity"]
CMD ["serve"]
