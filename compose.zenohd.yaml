# Run the official Eclipse Zenoh router (zenohd) instead of `aisle router`:
#
#   docker compose -f compose.yaml -f compose.zenohd.yaml up -d
#
# zenohd reads the same deploy/zenoh/router.json5 (listen tcp/0.0.0.0:7447, no multicast,
# usrpwd dictionary from the zenoh_users secret), so the services and their credentials do
# not change. Keep zenohd's version in step with the eclipse-zenoh Python package (1.10).
# Needs a registry that serves the image (not tried on machines without one).
services:
  router:
    image: eclipse/zenoh:${AISLE_ZENOH_VERSION:-1.10.2}
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    # The zenoh image has no `aisle health`: is the router's port open?
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447"]
