# Secure profile, layered on docker-compose.yml: mutual TLS to the router and its access-control
# list (deploy/zenoh/router-secure.json5). Each container gets the certificate folder of its
# identity (deploy/make-certs.sh writes deploy/certs/<name>/{ca,cert,key}.pem) at /certs/self and
# the secure client profile in place of the plain one, so the commands stay the same.
#
#   deploy/make-certs.sh
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.secure.yml up -d
#
# A host outside this compose project joins with --zenoh-config client-secure.json5 (paths edited)
# and --connect tls/<router-address>:7447; the router certificate must name that address (--san).
# FCP_CERTS: the folder make-certs.sh wrote, if not deploy/certs (make-certs.sh --out DIR).

x-secure-client: &secure-client ./zenoh/client-secure.json5:/zenoh/client.json5:ro

services:
  router:
    volumes:
      - ./zenoh/router-secure.json5:/zenoh/router.json5:ro
      - ${FCP_CERTS:-./certs}/router:/certs/self:ro

  perception-proc:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/perception_proc:/certs/self:ro"]

  decision:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/decision:/certs/self:ro"]

  decision-risk:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/decision:/certs/self:ro"]  # same role, same identity

  bounds:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/bounds:/certs/self:ro"]

  optimizer:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/optimizer:/certs/self:ro"]

  tracker:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/tracker:/certs/self:ro"]

  vehicle-bridge:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/vehicle_bridge:/certs/self:ro"]

  recorder:
    volumes: [*secure-client, "${FCP_CERTS:-./certs}/recorder:/certs/self:ro"]
