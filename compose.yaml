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
#   ARES_ROUTER_CONFIG  the router's Zenoh config (deploy/zenoh-router.json5: every program authenticates, an
#                       access-control list lets each do only its job; docs/security.md)
#   ARES_SECRETS        host folder of the deployment's passwords (./deploy/secrets, git-ignored): made by the
#                       `credentials` step on the first `up` (ares credentials --keep), kept after; copy it to
#                       the other machines of a deployment spread over several (docs/deploy.md)
#   ARES_RECORDINGS     host folder the recorder writes into (./recordings)
#   ARES_MOCAP_DIR      host folder of the mocap databases, for the replay profile (../shared/mocap)
#   ARES_REPLAY_FILE    the file to replay, inside that folder
#   ARES_LOG_LEVEL      DEBUG, INFO, WARNING or ERROR
# A test (tests/test_compose.py) parses this file and the Dockerfile: every command is an `ares`
# entry point whose flags and environment parse, every mounted file exists and parses.

name: ares

x-secrets: &secrets ${ARES_SECRETS:-./deploy/secrets}:/run/secrets/ares:ro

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
    ARES_CREDENTIALS_DIR: /run/secrets/ares   # each program joins as its role: sim as simulator, classify as classifier …
  volumes:
    - *secrets

services:
  # A random password per role (ares credentials), made once into ARES_SECRETS and kept on every
  # later start (--keep), before the router reads its users and the services their .cred files.
  credentials:
    image: ares-primitives:0.1.0
    build: .
    restart: "no"
    command: ["credentials", "/run/secrets/ares", "--keep"]
    volumes:
      - ${ARES_SECRETS:-./deploy/secrets}:/run/secrets/ares

  zenoh:
    image: eclipse/zenoh:1.10.2   # the same Zenoh version as the eclipse-zenoh pin in constraints.txt
    init: true
    restart: unless-stopped
    # zenohd has no --users: its dictionary file is set with --cfg (a JSON5 value)
    command: ["-c", "/etc/zenoh/zenoh-router.json5",
              "--cfg=transport/auth/usrpwd/dictionary_file:\"/run/secrets/ares/users.txt\""]
    depends_on:
      credentials:
        condition: service_completed_successfully
    volumes:
      - ${ARES_ROUTER_CONFIG:-./deploy/zenoh-router.json5}:/etc/zenoh/zenoh-router.json5:ro
      - *secrets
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
    # timing_jitter_s: the simulator runs at wall-clock pace, where commands can arrive a tick late
    # (shared.recognition.tracking_model.REALTIME_TIMING_JITTER_S, docs/recognition.md)
    command: ["classify", "--all", "--group", "classifiers", "--option", "timing_jitter_s=0.01"]

  recorder:
    <<: *service
    command: ["record", "--mcap", "recordings/ares-{time}.mcap", "--rotate-seconds", "3600"]
    volumes:
      - ${ARES_RECORDINGS:-./recordings}:/app/recordings
      - *secrets

  replayer:
    <<: *service
    profiles: [replay]
    restart: on-failure       # a replay ends by itself (exit 0); only a failure is retried
    command: ["replay", "/mocap/${ARES_REPLAY_FILE:-bandai-namco-1/dataset-1_punch_normal_002.bvh}", "--stream", "human"]
    volumes:
      - ${ARES_MOCAP_DIR:-../shared/mocap}:/mocap:ro
      - *secrets

  # One-off commands against the running system: docker compose run --rm ares <command> [options]
  ares:
    <<: *service
    profiles: [tools]
    restart: "no"
    command: ["watch", "--duration-s", "10", "--plain"]
