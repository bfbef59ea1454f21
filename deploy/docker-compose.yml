# The multi-machine layout in miniature: a zenohd router and one container per robocell process,
# each connecting to the router over mutual TLS with its own certificate and password, under the
# router's access control (services/security.py writes the configs).
#
#   python -m robocell.services.security setup-deploy   # once: secrets, client configs, data and out dirs,
#                                                       # .env (the containers run as the owner of those files)
#   docker compose -f deploy/docker-compose.yml up --build
#   robocell health --zenoh-config deploy/certs/cell1/cell/host.json5   # the CLI from the host
#
# Each container sees only its own identity's secrets directory (certs/<cell>/<role>/, mode 700,
# files 600: the CA certificate, its certificate, key, password and Zenoh config), mounted read-only;
# a missing source is an error (create_host_path: false), never an empty directory.
name: robocell

x-robocell: &robocell
  image: robocell:${ROBOCELL_VERSION:-0.1.0}
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  user: "${ROBOCELL_UID:-10001}:${ROBOCELL_GID:-10001}"
  depends_on:
    router: {condition: service_started}
  read_only: true
  tmpfs: [/tmp]

services:
  router:
    # The zenohd router; keep its version with the eclipse-zenoh Python package (pyproject.toml).
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    restart: unless-stopped
    command: ["-c", "/etc/robocell/router.json5"]
    ports: ["7447:7447"]
    volumes:
      - {type: bind, source: ./zenoh/router.json5, target: /etc/robocell/router.json5, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/router, target: /etc/robocell/secrets, read_only: true, bind: {create_host_path: false}}

  store:
    <<: *robocell
    command: ["robocell", "serve", "skill_store", "--zenoh-config", "/etc/robocell/secrets/store.json5",
              "--data-dir", "/var/lib/robocell/store"]
    healthcheck:
      # robocell health as the service's own identity (its grants let it ask the key it serves).
      test: ["CMD", "robocell", "health", "--service", "skill_store", "--timeout", "3",
             "--zenoh-config", "/etc/robocell/secrets/store.json5"]
      interval: 15s
      timeout: 20s
      retries: 4
      start_period: 60s
    volumes:
      - {type: bind, source: ./data/store, target: /var/lib/robocell/store, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/cell1/store, target: /etc/robocell/secrets, read_only: true, bind: {create_host_path: false}}

  learner:
    <<: *robocell
    command: ["robocell", "serve", "learner", "--zenoh-config", "/etc/robocell/secrets/learner.json5"]
    healthcheck:
      # robocell health as the service's own identity (its grants let it ask the key it serves).
      test: ["CMD", "robocell", "health", "--service", "learner", "--timeout", "3",
             "--zenoh-config", "/etc/robocell/secrets/learner.json5"]
      interval: 15s
      timeout: 20s
      retries: 4
      start_period: 60s
    volumes:
      - {type: bind, source: ./certs/cell1/learner, target: /etc/robocell/secrets, read_only: true, bind: {create_host_path: false}}

  recovery:
    <<: *robocell
    # Replicas need nothing of each other: each request goes to one live replica (docs/deployment.md).
    deploy: {replicas: 2}
    command: ["robocell", "serve", "recovery", "--zenoh-config", "/etc/robocell/secrets/recovery.json5"]
    healthcheck:
      # robocell health as the service's own identity (its grants let it ask the key it serves).
      test: ["CMD", "robocell", "health", "--service", "recovery", "--timeout", "3",
             "--zenoh-config", "/etc/robocell/secrets/recovery.json5"]
      interval: 15s
      timeout: 20s
      retries: 4
      start_period: 60s
    volumes:
      - {type: bind, source: ./certs/cell1/recovery, target: /etc/robocell/secrets, read_only: true, bind: {create_host_path: false}}

  sim:
    # The cell: runs the whole demo headless once against the services above (once they answer),
    # writes its report, MCAP log and figure to deploy/out on the host, and exits.
    <<: *robocell
    restart: "no"
    depends_on:
      router: {condition: service_started}
      store: {condition: service_healthy}
      learner: {condition: service_healthy}
      recovery: {condition: service_healthy}
    command: ["robocell", "demo", "--zenoh-config", "/etc/robocell/secrets/cell.json5",
              "--out", "/var/lib/robocell/out", "--json", "/var/lib/robocell/out/demo.json"]
    volumes:
      - {type: bind, source: ./out, target: /var/lib/robocell/out, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/cell1/cell, target: /etc/robocell/secrets, read_only: true, bind: {create_host_path: false}}
