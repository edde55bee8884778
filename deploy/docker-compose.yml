# timesight: router + perception + mapstore + planner; the simulated robot runs with `--profile sim`.
#   cp deploy/.env.example deploy/.env   # then set the tokens
#   docker compose -f deploy/docker-compose.yml --profile sim up --build
name: timesight

x-timesight: &timesight
  image: timesight:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  ipc: host # Zenoh shared memory between containers (large frames skip the TCP copy)
  depends_on:
    zenoh-router:
      condition: service_healthy
  volumes:
    - ./config:/etc/timesight:ro

x-zenoh-env: &zenoh-env
  TIMESIGHT_ROBOT: ${TIMESIGHT_ROBOT:-r1}
  TIMESIGHT_ZENOH__CONNECT: tcp/zenoh-router:7447
  TIMESIGHT_ZENOH__LISTEN: tcp/0.0.0.0:0 # peers link directly; the router introduces them

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "8000"]
    restart: unless-stopped
    ipc: host
    ports:
      - "7447:7447" # robot firmware bridges connect here
      - "8000:8000"
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null 'http://127.0.0.1:8000/@/*/router' || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 12

  mapstore:
    <<: *timesight
    command: ["mapstore", "--config", "/etc/timesight/mapstore.toml"]
    environment:
      <<: *zenoh-env
      TIMESIGHT_MAPSTORE__ADMIN_TOKEN: ${TIMESIGHT_ADMIN_TOKEN:?set TIMESIGHT_ADMIN_TOKEN in deploy/.env}
    ulimits:
      nice: 30 # lets the non-root mapping process raise itself to nice -10 (mapping_nice; docs/ARCHITECTURE.md)
    ports:
      - "8077:8077" # map API and viewer
    volumes:
      - ./config:/etc/timesight:ro
      - mapdata:/data
    healthcheck:
      test: ["CMD", "timesight", "health", "mapstore"]
      interval: 5s
      timeout: 5s
      retries: 12

  perception:
    <<: *timesight
    command: ["perception", "--config", "/etc/timesight/perception.toml"]
    environment:
      <<: *zenoh-env
    healthcheck:
      test: ["CMD", "timesight", "health", "perception"]
      interval: 5s
      timeout: 5s
      retries: 24

  planner:
    <<: *timesight
    command: ["planner", "--config", "/etc/timesight/planner.toml"]
    environment:
      <<: *zenoh-env
      TIMESIGHT_PLANNER__TOKEN: ${TIMESIGHT_API_TOKEN:?set TIMESIGHT_API_TOKEN in deploy/.env}
    depends_on:
      zenoh-router:
        condition: service_healthy
      mapstore:
        condition: service_healthy
    ports:
      - "8082:8082" # tasks API
    volumes:
      - ./config:/etc/timesight:ro
      - plannerdata:/data
    healthcheck:
      test: ["CMD", "timesight", "health", "planner"]
      interval: 5s
      timeout: 5s
      retries: 12

  sim:
    <<: *timesight
    profiles: ["sim"]
    command: ["sim", "--config", "/etc/timesight/sim.toml", "--world", "apartment"]
    environment:
      <<: *zenoh-env
    healthcheck:
      test: ["CMD", "timesight", "health", "sim"]
      interval: 5s
      timeout: 5s
      retries: 12

volumes:
  mapdata: {}
  plannerdata: {}
