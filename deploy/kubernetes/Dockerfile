# The image the manifests run (valex:latest): valex-learner and valex-actor on PATH, presets in
# /opt/valex/configs. Build from the repository root: docker build -f deploy/kubernetes/Dockerfile -t valex .
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release -p valex-learner

FROM python:3.11-slim-bookworm
WORKDIR /opt/valex
COPY --from=build /src/target/release/valex-learner /usr/local/bin/valex-learner
COPY actor-py actor-py
COPY configs configs
RUN pip install --no-cache-dir ./actor-py
