# FCP on a Zenoh router: one container per service, all in client mode, talking only to the router.
#
#   docker compose -f deploy/docker-compose.yml up -d --build            # plain TCP, trusted network
#   deploy/make-certs.sh && docker compose -f deploy/docker-compose.yml \
#       -f deploy/docker-compose.secure.yml up -d                         # mutual TLS + access control
#   docker compose -f deploy/docker-compose.yml ps                       # health = liveliness token
#
# Governor hand-over (a second decision process takes over, the old one leaves):
#   docker compose -f deploy/docker-compose.yml --profile handover up -d decision-risk
#   docker compose -f deploy/docker-compose.yml stop decision
#
# Without registry access (python:3.11 and eclipse/zenoh cannot be pulled), deploy/offline-images.sh
# makes both images locally first. FCP_BASE_IMAGE / FCP_ROUTER_IMAGE name other images; FCP_ROUTER_PORT
# publishes the router on another host port (default 7447).
#
# On several machines, run the router and some services here and the rest elsewhere with
# `--connect tcp/<router-address>:7447` (README, "Deploying on several machines").

x-fcp: &fcp
  image: fcp:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile
    args:
      BASE_IMAGE: ${FCP_BASE_IMAGE:-python:3.11.11-slim-bookworm}
  restart: unless-stopped
  depends_on:
    - router
  init: true  # forwards SIGTERM to the service, so `docker compose stop` closes sessions cleanly
  environment:
    # One run id for every service of this deployment: they reject messages of another run (a stray
    # `fcp run` or leftover process on the same router). Set FCP_RUN_ID to start a new run.
    FCP_RUN_ID: ${FCP_RUN_ID:-compose}
  stop_grace_period: 10s
  volumes:
    # The secure override mounts client-secure.json5 here instead, and the service's certificates.
    - ./zenoh/client.json5:/zenoh/client.json5:ro

x-health: &health
  interval: 10s
  timeout: 30s  # the check is a Python process: seconds of imports on a loaded 2-core machine
  retries: 3
  start_period: 60s  # the optimizer builds its solver on the first vehicle state

services:
  router:
    image: ${FCP_ROUTER_IMAGE:-eclipse/zenoh:1.10.2}
    restart: unless-stopped
    command: ["-c", "/zenoh/router.json5"]
    environment:
      RUST_LOG: ${FCP_ROUTER_LOG:-info}
    ports:
      - "${FCP_ROUTER_PORT:-7447}:7447"
    volumes:
      - ./zenoh/router.json5:/zenoh/router.json5:ro

  perception-proc:
    <<: *fcp
    command: ["fcp", "service", "perception_proc", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}"]
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "perception_proc", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  decision:
    <<: *fcp
    command: ["fcp", "service", "decision", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}", "--instance", "decision-main"]
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "decision", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  # The replacement governor of the hand-over (services/decision/node.py): it announces itself by
  # liveliness and takes over with a higher epoch, the old one steps down to standby; then
  # `docker compose stop decision`. Not started by a plain `up` (profile `handover`).
  decision-risk:
    <<: *fcp
    profiles: ["handover"]
    command: ["fcp", "service", "decision", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}", "--instance", "decision-risk", "--policy", "risk"]
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "decision", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  bounds:
    <<: *fcp
    command: ["fcp", "service", "bounds", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}"]
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "bounds", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  optimizer:
    <<: *fcp
    command: ["fcp", "service", "optimizer", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}"]
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "optimizer", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  tracker:
    <<: *fcp
    command: ["fcp", "service", "tracker", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}"]
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "tracker", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  # The simulated car and world. On the MuSHR car this container runs on the car's computer
  # (--bridge mushr once that backend exists); the other stages may run on a workstation.
  vehicle-bridge:
    <<: *fcp
    # FCP_CLOCK: sim (lockstep: the drive is `fcp sim`'s whatever the load, at most FCP_TIME_SCALE × real time)
    # or wall (real time); FCP_PAUSE_AT=T pauses the simulated clock at T s until an admin `clock` resume. The
    # first step waits for every stage and the recorder, so the log holds the drive from its first message.
    command: ["fcp", "service", "vehicle_bridge", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}", "--bridge", "sim",
              "--scenario", "/opt/fcp/scenarios/${FCP_SCENARIO:-paper_comparative}.json",
              "--clock", "${FCP_CLOCK:-sim}", "--time-scale", "${FCP_TIME_SCALE:-1}", "--pause-at", "${FCP_PAUSE_AT:-}",
              "--lockstep-stages", "perception_proc,decision,bounds,optimizer,tracker,recorder",
              "--report", "/data/report.json", "--plot", "/data/run.png"]
    volumes:
      - ./zenoh/client.json5:/zenoh/client.json5:ro
      - fcp-data:/data
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "vehicle_bridge", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

  # Every fcp/** message into an MCAP file on the fcp-data volume (services/recorder: the output
  # file is its positional argument; a restart starts the file anew).
  recorder:
    <<: *fcp
    command: ["python", "-m", "services.recorder", "/data/run.mcap", "--zenoh-config", "/zenoh/client.json5",
              "--namespace", "${FCP_NAMESPACE:-ego}"]
    volumes:
      - ./zenoh/client.json5:/zenoh/client.json5:ro
      - fcp-data:/data
    healthcheck:
      <<: *health
      test: ["CMD", "fcp", "status", "--service", "recorder", "--zenoh-config", "/zenoh/client.json5",
             "--namespace", "${FCP_NAMESPACE:-ego}", "--timeout", "3"]

volumes:
  fcp-data:
