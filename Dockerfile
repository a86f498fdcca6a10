# The dashboard as a container: builds the release binary, then serves the shipped models on
# 0.0.0.0:8080 behind an access token.
#
#   docker build -t intervene .
#   docker run -p 8080:8080 -e INTERVENE_TOKEN=$(openssl rand -hex 16) intervene
#
# then open http://localhost:8080/?token=<the token>. Without a token of 16+ characters the
# server refuses to start, since it binds beyond loopback.

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
# CPU only: `intervene-cli` leaves out burn's wgpu backend unless built with `--features gpu`.
RUN cargo build --release --locked -p intervene-cli

FROM debian:bookworm-slim
RUN useradd --system --create-home --home-dir /home/intervene intervene
COPY --from=build /src/target/release/intervene /usr/local/bin/intervene
COPY web /app/web
# Only what `serve` reads: the page and the shipped models (8 MB; the study's runs and the
# ablation checkpoints stay out, and out of the build context: .dockerignore).
COPY assets/models /app/assets/models
USER intervene
EXPOSE 8080
ENTRYPOINT ["intervene", "serve", "--host", "0.0.0.0", "--port", "8080", "--public", "--web", "/app/web", "--models", "/app/assets/models"]
