# Zenoh with user/password authentication and access control (deploy/zenoh/router-acl.json5), on top of
# docker-compose.yml:
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.acl.yml --profile sim up --build
# Every service joins as a client of the router, so all its traffic passes the router's rules.
x-client: &client
  TIMESIGHT_ZENOH__MODE: client
  TIMESIGHT_ZENOH__LISTEN: "[]"

services:
  zenoh-router:
    command: ["-c", "/etc/zenoh/router-acl.json5", "--rest-http-port", "8000"]
    volumes:
      - ./zenoh/router-acl.json5:/etc/zenoh/router-acl.json5:ro
    configs:
      - source: zenoh-users
        target: /etc/zenoh/users.txt

  mapstore:
    environment:
      <<: *client
      TIMESIGHT_ZENOH__USER: mapstore
      TIMESIGHT_ZENOH__PASSWORD: ${TIMESIGHT_ZENOH_MAPSTORE_PASSWORD:?set TIMESIGHT_ZENOH_MAPSTORE_PASSWORD in deploy/.env}

  perception:
    environment:
      <<: *client
      TIMESIGHT_ZENOH__USER: perception
      TIMESIGHT_ZENOH__PASSWORD: ${TIMESIGHT_ZENOH_PERCEPTION_PASSWORD:?set TIMESIGHT_ZENOH_PERCEPTION_PASSWORD in deploy/.env}

  planner:
    environment:
      <<: *client
      TIMESIGHT_ZENOH__USER: planner
      TIMESIGHT_ZENOH__PASSWORD: ${TIMESIGHT_ZENOH_PLANNER_PASSWORD:?set TIMESIGHT_ZENOH_PLANNER_PASSWORD in deploy/.env}

  sim:
    environment:
      <<: *client
      TIMESIGHT_ZENOH__USER: robot
      TIMESIGHT_ZENOH__PASSWORD: ${TIMESIGHT_ZENOH_ROBOT_PASSWORD:?set TIMESIGHT_ZENOH_ROBOT_PASSWORD in deploy/.env}

configs:
  zenoh-users: # the router's dictionary file: one user:password per line
    content: |
      robot:${TIMESIGHT_ZENOH_ROBOT_PASSWORD:?set TIMESIGHT_ZENOH_ROBOT_PASSWORD in deploy/.env}
      perception:${TIMESIGHT_ZENOH_PERCEPTION_PASSWORD:?set TIMESIGHT_ZENOH_PERCEPTION_PASSWORD in deploy/.env}
      mapstore:${TIMESIGHT_ZENOH_MAPSTORE_PASSWORD:?set TIMESIGHT_ZENOH_MAPSTORE_PASSWORD in deploy/.env}
      planner:${TIMESIGHT_ZENOH_PLANNER_PASSWORD:?set TIMESIGHT_ZENOH_PLANNER_PASSWORD in deploy/.env}
