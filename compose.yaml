# aisle with docker compose: one zenoh router and the five services, each in its container.
#
#   deploy/make-secrets.sh                          # once: zenoh passwords and the API token
#   docker compose up -d --build                    # with a registry (python:3.11-slim)
#   make compose-up                                 # without one: builds a local base first
#
# Everything is configured by environment variables (a .env file beside this one works too):
#
#   AISLE_BASE_IMAGE   image the aisle image is built on (python:3.11-slim; make compose-up
#                      uses aisle-base:bookworm from deploy/build-base-image.sh)
#   AISLE_SITE         the warehouse site: the key chunk after aisle/@v1/ (dc1)
#   AISLE_HTTP_PORT    host port of the gateway's REST API and dashboard (8000)
#   AISLE_HAP_MODE     human-aware planner: nhir, shir or phir (phir)
#   AISLE_HIR_MODE     intention recognition: shir or phir (phir; shir with AISLE_HAP_MODE=shir)
#   AISLE_SCENARIO     scenario file: deploy/scenarios/x.json is /scenarios/x.json; empty: one
#                      generated from AISLE_SEED with AISLE_ROBOTS robots, AISLE_HUMANS workers
#   AISLE_SPEED        simulated seconds per wall second (1)
#   AISLE_LOG_LEVEL    DEBUG, INFO, WARNING or ERROR (INFO)
#   AISLE_HEALTH_INTERVAL  how often each healthcheck runs (10s)
#
# Zenoh authentication is on: the router accepts only the users in its usrpwd dictionary
# (secret zenoh_users), and each service logs in with its own password (secret
# zenoh_password_<service>), read from /run/secrets through AISLE_PASSWORD_FILE. Neither is
# in the image. The router's access control (deploy/zenoh/router.json5) lets each user publish
# only on its own keys (docs/deploy.md, "Roles"). To run the official zenohd as the router, see
# compose.zenohd.yaml.

x-aisle-image: &aisle-image
  image: aisle:${AISLE_IMAGE_TAG:-local}
  # One image for every service; the router runs it too (it has no build section of its own,
  # so that compose.zenohd.yaml can swap in another image).
  build:
    context: .
    dockerfile: deploy/Dockerfile
    args:
      BASE_IMAGE: ${AISLE_BASE_IMAGE:-python:3.11-slim}
  init: true # a real PID 1: SIGTERM reaches aisle, which closes its session cleanly
  restart: unless-stopped
  stop_grace_period: 10s
  networks: [bus]
  depends_on:
    router:
      condition: service_healthy

x-bus-env: &bus-env
  AISLE_SITE: ${AISLE_SITE:-dc1}
  AISLE_CONNECT: tcp/router:7447
  AISLE_PASSWORD_FILE: /run/secrets/zenoh_password
  AISLE_LOG_LEVEL: ${AISLE_LOG_LEVEL:-INFO}
  AISLE_LAYOUT: ${AISLE_LAYOUT:-default}

x-health: &health
  interval: ${AISLE_HEALTH_INTERVAL:-10s}
  timeout: 10s
  retries: 3
  start_period: 60s

services:
  router:
    image: aisle:${AISLE_IMAGE_TAG:-local}
    init: true
    restart: unless-stopped
    command: ["router"]
    environment:
      AISLE_ZENOH_CONFIG_FILE: /etc/aisle/zenoh/router.json5
      # The same as in router.json5, given again so that the router's log tells them.
      AISLE_LISTEN: tcp/0.0.0.0:7447
      AISLE_CREDENTIALS_FILE: /run/secrets/zenoh_users
      AISLE_LOG_LEVEL: ${AISLE_LOG_LEVEL:-INFO}
      # The credentials of the router's own healthcheck (a client like any other).
      AISLE_USER: router
      AISLE_PASSWORD_FILE: /run/secrets/zenoh_password
      AISLE_SITE: ${AISLE_SITE:-dc1}
    volumes:
      - ./deploy/zenoh/router.json5:/etc/aisle/zenoh/router.json5:ro
    secrets:
      - zenoh_users
      - source: zenoh_password_router
        target: zenoh_password
    networks: [bus]
    healthcheck:
      <<: *health
      test: ["CMD", "aisle", "health", "--connect", "tcp/127.0.0.1:7447"]
      start_period: 30s

  sim:
    <<: *aisle-image
    command: ["sim", "--clock", "realtime", "--human-plans", "hap"]
    environment:
      <<: *bus-env
      AISLE_USER: sim
      AISLE_SCENARIO: ${AISLE_SCENARIO:-}
      AISLE_SEED: ${AISLE_SEED:-0}
      AISLE_ROBOTS: ${AISLE_ROBOTS:-20}
      AISLE_HUMANS: ${AISLE_HUMANS:-1}
      AISLE_SPEED: ${AISLE_SPEED:-1}
    volumes:
      - ./deploy/scenarios:/scenarios:ro
    secrets:
      - source: zenoh_password_sim
        target: zenoh_password
    healthcheck:
      <<: *health
      test: ["CMD", "aisle", "health", "sim"]

  fleet:
    <<: *aisle-image
    command: ["fleet"]
    environment:
      <<: *bus-env
      AISLE_USER: fleet
    secrets:
      - source: zenoh_password_fleet
        target: zenoh_password
    healthcheck:
      <<: *health
      test: ["CMD", "aisle", "health", "fleet"]

  hir:
    <<: *aisle-image
    command: ["hir"]
    environment:
      <<: *bus-env
      AISLE_USER: hir
      AISLE_HIR_MODE: ${AISLE_HIR_MODE:-phir}
    secrets:
      - source: zenoh_password_hir
        target: zenoh_password
    healthcheck:
      <<: *health
      test: ["CMD", "aisle", "health", "hir"]

  hap:
    <<: *aisle-image
    command: ["hap"]
    environment:
      <<: *bus-env
      AISLE_USER: hap
      AISLE_HIR_MODE: ${AISLE_HAP_MODE:-phir}
    secrets:
      - source: zenoh_password_hap
        target: zenoh_password
    healthcheck:
      <<: *health
      test: ["CMD", "aisle", "health", "hap"]

  gateway:
    <<: *aisle-image
    command: ["gateway"]
    environment:
      <<: *bus-env
      AISLE_USER: gateway
      AISLE_HOST: 0.0.0.0
      AISLE_PORT: "8000"
      AISLE_DATABASE_URL: sqlite:////var/lib/aisle/gateway.db
      AISLE_API_TOKEN_FILE: /run/secrets/api_token
    secrets:
      - source: zenoh_password_gateway
        target: zenoh_password
      - api_token
    volumes:
      - gateway-data:/var/lib/aisle
    # bus: the router and the services; web: the published HTTP port only. Cutting the
    # gateway off the bus (docker network disconnect) leaves its API reachable.
    networks: [bus, web]
    ports:
      - "${AISLE_HTTP_BIND:-127.0.0.1}:${AISLE_HTTP_PORT:-8000}:8000"
    healthcheck:
      <<: *health
      test:
        - CMD
        - python
        - -c
        - "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=5).status != 200)"

networks:
  bus:
  web:

volumes:
  gateway-data:

secrets:
  zenoh_users:
    file: ./deploy/secrets/zenoh_users
  zenoh_password_router:
    file: ./deploy/secrets/zenoh_password_router
  zenoh_password_sim:
    file: ./deploy/secrets/zenoh_password_sim
  zenoh_password_fleet:
    file: ./deploy/secrets/zenoh_password_fleet
  zenoh_password_hir:
    file: ./deploy/secrets/zenoh_password_hir
  zenoh_password_hap:
    file: ./deploy/secrets/zenoh_password_hap
  zenoh_password_gateway:
    file: ./deploy/secrets/zenoh_password_gateway
  api_token:
    file: ./deploy/secrets/api_token
