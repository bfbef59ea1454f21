# The multi-machine layout in miniature: a zenohd router and one container per robocell process,
# each connecting to the router over mutual TLS with its own certificate and password, under the
# router's access control (services/security.py writes the configs in zenoh/).
#
#   deploy/make-certs.sh            # once: local CA, certificates, passwords into deploy/certs/
#   docker compose -f deploy/docker-compose.yml up --build
#
# Each container sees only its own files: the CA certificate, its certificate, key and password
# (mounted read-only, one bind per file; a missing file is an error, not an empty directory).
name: robocell

x-robocell: &robocell
  image: robocell:${ROBOCELL_VERSION:-0.1.0}
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  depends_on: [router]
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
      - {type: bind, source: ./certs/ca.pem, target: /etc/robocell/certs/ca.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/router.pem, target: /etc/robocell/certs/router.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/router.key, target: /etc/robocell/certs/router.key, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/credentials.txt, target: /etc/robocell/certs/credentials.txt, read_only: true, bind: {create_host_path: false}}

  store:
    <<: *robocell
    command: ["robocell", "serve", "skill_store", "--zenoh-config", "/etc/robocell/store.json5",
              "--data-dir", "/var/lib/robocell/store"]
    volumes:
      - {type: volume, source: store-data, target: /var/lib/robocell/store}
      - {type: bind, source: ./zenoh/store.json5, target: /etc/robocell/store.json5, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/ca.pem, target: /etc/robocell/certs/ca.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/store.pem, target: /etc/robocell/certs/store.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/store.key, target: /etc/robocell/certs/store.key, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/store.password, target: /etc/robocell/certs/store.password, read_only: true, bind: {create_host_path: false}}

  learner:
    <<: *robocell
    command: ["robocell", "serve", "learner", "--zenoh-config", "/etc/robocell/learner.json5"]
    volumes:
      - {type: bind, source: ./zenoh/learner.json5, target: /etc/robocell/learner.json5, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/ca.pem, target: /etc/robocell/certs/ca.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/learner.pem, target: /etc/robocell/certs/learner.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/learner.key, target: /etc/robocell/certs/learner.key, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/learner.password, target: /etc/robocell/certs/learner.password, read_only: true, bind: {create_host_path: false}}

  recovery:
    <<: *robocell
    command: ["robocell", "serve", "recovery", "--zenoh-config", "/etc/robocell/recovery.json5"]
    volumes:
      - {type: bind, source: ./zenoh/recovery.json5, target: /etc/robocell/recovery.json5, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/ca.pem, target: /etc/robocell/certs/ca.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/recovery.pem, target: /etc/robocell/certs/recovery.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/recovery.key, target: /etc/robocell/certs/recovery.key, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/recovery.password, target: /etc/robocell/certs/recovery.password, read_only: true, bind: {create_host_path: false}}

  sim:
    # The cell: runs the whole demo headless once against the services above, writes its report,
    # MCAP log and figure to the sim-out volume, and exits.
    <<: *robocell
    restart: "no"
    depends_on: [router, store, learner, recovery]
    command: ["robocell", "demo", "--zenoh-config", "/etc/robocell/cell.json5",
              "--out", "/var/lib/robocell/out", "--json", "/var/lib/robocell/out/demo.json"]
    volumes:
      - {type: volume, source: sim-out, target: /var/lib/robocell/out}
      - {type: bind, source: ./zenoh/cell.json5, target: /etc/robocell/cell.json5, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/ca.pem, target: /etc/robocell/certs/ca.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/cell.pem, target: /etc/robocell/certs/cell.pem, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/cell.key, target: /etc/robocell/certs/cell.key, read_only: true, bind: {create_host_path: false}}
      - {type: bind, source: ./certs/cell.password, target: /etc/robocell/certs/cell.password, read_only: true, bind: {create_host_path: false}}

volumes:
  store-data:
  sim-out:
