# resight as containers on one machine: a Zenoh router and one container per service, each its own image
# (deploy/Dockerfile: a multi-stage build, one target per service holding only what that service imports).
#   docker compose build && docker compose up -d      dashboard on http://127.0.0.1:8080/, Foxglove ws://127.0.0.1:8765
#   make compose-test                                 all of it, proven: build, up, one mission, down
# Every container shares the host's network (network_mode: host) and everything listens on 127.0.0.1, as
# `resight up` does: nothing is reachable from another machine, the Tello emulator's UDP and the router
# stay on loopback, and no container network (no bridge, no NAT) is made. The simulated rover base's
# serial line crosses containers as TCP (the sim listens on 127.0.0.1:7450, rover_sensing opens
# socket://127.0.0.1:7450); a pty would not cross them.
# Settings: RESIGHT_ENV (dev | prod; prod needs RESIGHT_DASHBOARD_TOKEN, which reaches the dashboard),
# RESIGHT_LOG_LEVEL, RESIGHT_DASHBOARD_PORT, RESIGHT_FOXGLOVE_PORT; `docker compose --env-file deploy/env.example` for a deployment.
name: resight

x-build: &build
  context: .
  dockerfile: deploy/Dockerfile
  # the build reaches PyPI the way the host does (there is no container network)
  network: host
  args:
    # the services' base (deploy/Dockerfile): python:3.11-slim-bookworm itself unless a base with the same
    # Python and no pip is given (make compose-test's stand-in sets it)
    RUNTIME_IMAGE: ${RESIGHT_RUNTIME_IMAGE:-python:3.11-slim-bookworm}

x-resight-service: &resight-service
  restart: unless-stopped
  init: true
  network_mode: host
  stop_signal: SIGTERM
  stop_grace_period: 5s
  depends_on:
    router:
      condition: service_healthy
  volumes:
    - resight-run:/run/resight
    - resight-data:/data

x-resight-env: &resight-env
  RESIGHT_BUS_MODE: client
  RESIGHT_BUS_CONNECT: tcp/127.0.0.1:7447
  RESIGHT_RUN_DIR: /run/resight
  RESIGHT_DATA_DIR: /data
  RESIGHT_INSTANCE: "0"
  RESIGHT_ENV: ${RESIGHT_ENV:-dev}
  RESIGHT_LOG_LEVEL: ${RESIGHT_LOG_LEVEL:-INFO}

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    restart: unless-stopped
    init: true
    network_mode: host
    command: ["-l", "tcp/127.0.0.1:7447", "--no-multicast-scouting", "--rest-http-port", "127.0.0.1:8000"]
    healthcheck:
      # the router's admin space over its REST plugin answers once it is up
      test: ["CMD-SHELL", "wget -q -O - 'http://127.0.0.1:8000/@/*/router' >/dev/null || exit 1"]
      interval: 2s
      timeout: 3s
      retries: 30
      start_period: 5s

  sim:
    <<: *resight-service
    image: resight-sim:latest
    command: ["python", "-m", "resight_sim"]
    build:
      <<: *build
      target: sim
    environment:
      <<: *resight-env
      RESIGHT_SIM_SERIAL_LINK: tcp
      RESIGHT_SIM_SERIAL_HOST: 127.0.0.1
      RESIGHT_SIM_SERIAL_TCP_PORT: "7450"

  rover_sensing:
    <<: *resight-service
    image: resight-rover_sensing:latest
    command: ["python", "-m", "resight_rover_sensing"]
    build:
      <<: *build
      target: rover_sensing
    environment:
      <<: *resight-env
      RESIGHT_ROVER_SENSING_SERIAL_PORT: socket://127.0.0.1:7450

  map_store:
    <<: *resight-service
    image: resight-map_store:latest
    command: ["python", "-m", "resight_map_store"]
    build:
      <<: *build
      target: map_store
    environment:
      <<: *resight-env

  renderer:
    <<: *resight-service
    image: resight-renderer:latest
    command: ["python", "-m", "resight_renderer"]
    build:
      <<: *build
      target: renderer
    environment:
      <<: *resight-env

  drone_link:
    <<: *resight-service
    image: resight-drone_link:latest
    command: ["python", "-m", "resight_drone_link"]
    build:
      <<: *build
      target: drone_link
    environment:
      <<: *resight-env

  tracker:
    <<: *resight-service
    image: resight-tracker:latest
    command: ["python", "-m", "resight_tracker"]
    build:
      <<: *build
      target: tracker
    environment:
      <<: *resight-env

  mission:
    <<: *resight-service
    image: resight-mission:latest
    command: ["python", "-m", "resight_mission"]
    build:
      <<: *build
      target: mission
    environment:
      <<: *resight-env

  dashboard:
    <<: *resight-service
    image: resight-dashboard:latest
    command: ["python", "-m", "resight_dashboard"]
    build:
      <<: *build
      target: dashboard
    environment:
      <<: *resight-env
      RESIGHT_DASHBOARD_HOST: 127.0.0.1
      RESIGHT_DASHBOARD_PORT: ${RESIGHT_DASHBOARD_PORT:-8080}
      # required with RESIGHT_ENV=prod; an `environment:` entry, so a value from the shell or from
      # `--env-file` reaches the container (an env file alone only fills ${...} in this file)
      RESIGHT_DASHBOARD_TOKEN:

  # the bus, live, for Foxglove (its default connection, ws://127.0.0.1:8765; no authentication: loopback)
  foxglove_bridge:
    <<: *resight-service
    image: resight-foxglove_bridge:latest
    command: ["python", "-m", "resight_foxglove_bridge"]
    build:
      <<: *build
      target: foxglove_bridge
    environment:
      <<: *resight-env
      RESIGHT_FOXGLOVE_HOST: 127.0.0.1
      RESIGHT_FOXGLOVE_PORT: ${RESIGHT_FOXGLOVE_PORT:-8765}

volumes:
  resight-run:
  resight-data:
