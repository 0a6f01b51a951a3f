# localmap under Docker Compose: set-up (a), a Zenoh router with the services as its clients.
#
# One machine, everything:           docker compose up -d
# Split across two boards (docs/deploy.md):
#   board A (the Pi, Hokuyo wired):   docker compose up -d router scanner
#   board B (Jetson or laptop):       ZENOH_ROUTER=tcp/192.168.1.10:7447 \
#                                       docker compose up -d --no-deps mapper viewer
#   (board A's address: containers do not resolve mDNS .local names)
# With ROS 2 on the same host:        docker compose --profile ros2 up -d
#
# The Zenoh files come from ./config (mounted read-only); every service reads its own through
# ZENOH_CONFIG, and the flags in `command` override it (here: the router's address).
# The secured profile (mutual TLS + access control at the router) needs the certificates in
# ./certs (`localmap certs init --dir certs`) and its variables:
#   docker compose --env-file config/secure/compose.env up -d
x-localmap: &localmap
  image: localmap:latest
  build: .
  init: true
  restart: unless-stopped
  environment: &env
    PYTHONUNBUFFERED: "1"
    LOCALMAP_PREFIX: ${LOCALMAP_PREFIX:-localmap}
  volumes: &volumes
    - ./config:/etc/localmap/zenoh:ro
    # The secured profile's certificates (LOCALMAP_CERTS=./certs in config/secure/compose.env).
    - ${LOCALMAP_CERTS:-./deploy/no-certs}:/etc/localmap/certs:ro
  depends_on:
    - router

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}  # the zenoh of our eclipse-zenoh wheel
    init: true
    restart: unless-stopped
    # The image's entrypoint is zenohd; these are its flags.
    command: ["-c", "/etc/localmap/zenoh/${LOCALMAP_ROUTER_CONFIG:-router.json5}"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    volumes: *volumes
    ports:
      - "7447:7447/tcp"  # the clients on other boards dial this

  scanner:
    <<: *localmap
    command:
      - scanner
      - --port
      - /dev/hokuyo
      - -e
      - ${ZENOH_ROUTER:-tcp/router:7447}
    environment:
      <<: *env
      ZENOH_CONFIG: /etc/localmap/zenoh/${LOCALMAP_ZENOH:-client}/scanner.json5
    # The udev rule's stable name (deploy/udev/99-hokuyo.rules). A container keeps the device
    # node it started with: after re-plugging the scanner, `docker compose restart scanner`.
    devices:
      - /dev/hokuyo:/dev/hokuyo

  mapper:
    <<: *localmap
    command: ["mapper", "-e", "${ZENOH_ROUTER:-tcp/router:7447}"]
    environment:
      <<: *env
      ZENOH_CONFIG: /etc/localmap/zenoh/${LOCALMAP_ZENOH:-client}/mapper.json5

  viewer:
    <<: *localmap
    command: ["view", "--bind", "0.0.0.0", "-e", "${ZENOH_ROUTER:-tcp/router:7447}"]
    environment:
      <<: *env
      ZENOH_CONFIG: /etc/localmap/zenoh/${LOCALMAP_ZENOH:-client}/viewer.json5
    ports:
      - "8765:8765/tcp"  # http://HOST:8765/

  ros2-bridge:
    profiles: ["ros2"]
    image: eclipse/zenoh-bridge-ros2dds:${ZENOH_BRIDGE_VERSION:-1.10.0}
    init: true
    restart: unless-stopped
    # Host networking: DDS discovers ROS 2 nodes by UDP multicast, which Docker's bridge
    # network does not carry. On the host network the router is the port it publishes.
    network_mode: host
    command:
      - -c
      - /etc/localmap/zenoh/${LOCALMAP_BRIDGE_CONFIG:-ros2-bridge.json5}
      - -e
      - ${ZENOH_BRIDGE_ROUTER:-tcp/127.0.0.1:7447}
    volumes: *volumes
    environment:
      ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
      ROS_DISTRO: ${ROS_DISTRO:-jazzy}
    depends_on:
      - router
