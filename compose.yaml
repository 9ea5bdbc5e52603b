# resight as containers on one laptop: a Zenoh router and one container per service.
#   docker compose up --build          dashboard on http://127.0.0.1:8765/
# Multicast does not cross Docker networks, so every service connects to tcp/router:7447.
# The simulator's Tello emulator speaks UDP on loopback: drone_link and rover_sensing share the sim
# container's network namespace (and the run volume, where the sim leaves its rendezvous files).
# A pseudo-terminal does not cross containers: the simulated rover base must be reached through a
# network serial URL (pyserial's socket://) when sim and rover_sensing are separate containers.
name: resight

x-resight-service: &resight-service
  image: resight:latest
  build:
    context: .
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  init: true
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
  RESIGHT_BUS_CONNECT: tcp/router:7447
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
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    ports:
      - "127.0.0.1:7447:7447"
    healthcheck:
      # the router's admin space over its REST plugin answers once it is up
      test: ["CMD-SHELL", "wget -q -O - 'http://127.0.0.1:8000/@/*/router' >/dev/null || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s

  sim:
    <<: *resight-service
    command: ["python", "-m", "resight_sim"]
    environment:
      <<: *resight-env

  rover_sensing:
    <<: *resight-service
    command: ["python", "-m", "resight_rover_sensing"]
    network_mode: "service:sim"
    depends_on:
      router:
        condition: service_healthy
      sim:
        condition: service_started
    environment:
      <<: *resight-env

  map_store:
    <<: *resight-service
    command: ["python", "-m", "resight_map_store"]
    environment:
      <<: *resight-env

  renderer:
    <<: *resight-service
    command: ["python", "-m", "resight_renderer"]
    environment:
      <<: *resight-env

  drone_link:
    <<: *resight-service
    command: ["python", "-m", "resight_drone_link"]
    network_mode: "service:sim"
    depends_on:
      router:
        condition: service_healthy
      sim:
        condition: service_started
    environment:
      <<: *resight-env

  tracker:
    <<: *resight-service
    command: ["python", "-m", "resight_tracker"]
    environment:
      <<: *resight-env

  mission:
    <<: *resight-service
    command: ["python", "-m", "resight_mission"]
    environment:
      <<: *resight-env

  dashboard:
    <<: *resight-service
    command: ["python", "-m", "resight_dashboard"]
    ports:
      - "127.0.0.1:${RESIGHT_DASHBOARD_PORT:-8765}:8765"
    environment:
      <<: *resight-env
      RESIGHT_DASHBOARD_HOST: 0.0.0.0
      RESIGHT_DASHBOARD_PORT: "8765"
    # RESIGHT_ENV=prod needs RESIGHT_DASHBOARD_TOKEN: `docker compose --env-file deploy/env.example up`

volumes:
  resight-run:
  resight-data:
