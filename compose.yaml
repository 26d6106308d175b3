# The Ares system on Docker Compose: the Zenoh router (the eclipse/zenoh image, its config mounted)
# and every service in its own container, all from the one project image (Dockerfile), each a
# Zenoh client of the router. docs/deploy.md: the layout, spreading it over machines, recordings.
#
#   docker compose up -d --build           # router, simulator, controller, the classifier, recorder
#   docker compose run --rm ares perform jab --target 0.56 0.15 1.47 --wait
#   docker compose run --rm ares watch
#   docker compose --profile replay up replayer     # a human punch from the mocap folder
#   docker compose down                     # SIGTERM: every service stops cleanly, files finished
#
# Settings (environment or an .env file beside this one; defaults in ${...:-default}):
#   ARES_ROUTER_BIND    host address the router's port is published on (127.0.0.1: this host only)
#   ARES_ROUTER_PORT    host port of the router (7447)
#   ARES_ROUTER         where the services connect (tcp/zenoh:7447; another host's router: docs/deploy.md)
#   ARES_ROUTER_CONFIG  the router's Zenoh config (deploy/zenoh-router.minimal.json5)
#   ARES_RECORDINGS     host folder the recorder writes into (./recordings)
#   ARES_MOCAP_DIR      host folder of the mocap databases, for the replay profile (../shared/mocap)
#   ARES_REPLAY_FILE    the file to replay, inside that folder
#   ARES_LOG_LEVEL      DEBUG, INFO, WARNING or ERROR
# A test (tests/test_compose.py) parses this file and the Dockerfile: every command is an `ares`
# entry point whose flags and environment parse, every mounted file exists and parses.

name: ares

x-service: &service
  image: ares-primitives:0.1.0
  build: .
  init: true
  restart: unless-stopped
  stop_grace_period: 30s      # the recorder finishes its MCAP file on SIGTERM
  depends_on: [zenoh]
  environment:
    ARES_MODE: client         # everything through the router: the containers' peers cannot reach each other's loopback
    ARES_CONNECT: ${ARES_ROUTER:-tcp/zenoh:7447}
    ARES_LOG_LEVEL: ${ARES_LOG_LEVEL:-INFO}

services:
  zenoh:
    image: eclipse/zenoh:1.10.2   # the same Zenoh version as the eclipse-zenoh pin in constraints.txt
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/zenoh-router.json5"]
    volumes:
      - ${ARES_ROUTER_CONFIG:-./deploy/zenoh-router.minimal.json5}:/etc/zenoh/zenoh-router.json5:ro
    ports:
      - "${ARES_ROUTER_BIND:-127.0.0.1}:${ARES_ROUTER_PORT:-7447}:7447"

  simulator:
    <<: *service
    command: ["sim", "--pace", "realtime"]

  controller:
    <<: *service
    command: ["controller"]

  # One classifier process for every primitive (measured faster than a process per primitive:
  # docs/classifier-service.md); `docker compose up --scale classifier=3` runs three that share the
  # streams (--group: each stream is classified by one of them; docs/deploy.md).
  classifier:
    <<: *service
    command: ["classify", "--all", "--group", "classifiers"]

  recorder:
    <<: *service
    command: ["record", "--mcap", "recordings/ares-{time}.mcap", "--rotate-seconds", "3600"]
    volumes:
      - ${ARES_RECORDINGS:-./recordings}:/app/recordings

  replayer:
    <<: *service
    profiles: [replay]
    restart: on-failure       # a replay ends by itself (exit 0); only a failure is retried
    command: ["replay", "/mocap/${ARES_REPLAY_FILE:-bandai-namco-1/dataset-1_punch_normal_002.bvh}", "--stream", "human"]
    volumes:
      - ${ARES_MOCAP_DIR:-../shared/mocap}:/mocap:ro

  # One-off commands against the running system: docker compose run --rm ares <command> [options]
  ares:
    <<: *service
    profiles: [tools]
    restart: "no"
    command: ["watch", "--duration-s", "10", "--plain"]
