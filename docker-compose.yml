# lieswarm on Docker Compose: a zenoh router, the world, 4 agents and the coordinator (with its recorder),
# each its own container, all meeting at the router (tcp/router:7447: multicast does not cross Docker
# networks, so every service names the router explicitly and multicast scouting is off).
#
#   mkdir -p runs scenarios
#   python3 -c "from swarm.scenario import load_scenario as l; print(l('tc-biinvariant-so3-ring', n_agents=4).to_toml())" \
#       > scenarios/so3-4.toml            # n_agents must equal the number of agent-K services below (4)
#   # compose reads ./.env. It holds the secret: keep it out of git; write a new one for every run.
#   cat > .env <<EOF
#   SCENARIO=/scenarios/so3-4.toml
#   RUN_ID=so3-$(date +%Y%m%d-%H%M%S)
#   LIESWARM_SECRET=$(python3 -c "import secrets; print(secrets.token_hex(32))")
#   SWARM_UID=$(id -u)
#   SWARM_GID=$(id -g)
#   EOF
#   docker compose build
#   docker compose run --rm coordinator   # starts router, world, agents; exits with the run's exit code
#   docker compose down
#
# The run lands in ./runs/$RUN_ID/ (run.json, summary.json, trajectory.npz, recording.rrd). More agents: add
# agent-4, agent-5, ... (same block, next --id), list them under the coordinator's depends_on, and use a
# scenario with that n_agents. Several hosts and TLS: docs/deployment.md.

x-env:  # every variable this file reads (from the shell or ./.env); tests/test_compose.py checks the list
  SCENARIO: "a built-in scenario name (swarm scenarios) or a TOML path under /scenarios (= ./scenarios), n_agents = 4"
  RUN_ID: "the run id all processes of the run share, e.g. compose-1; the run is written to ./runs/<RUN_ID>/"
  LIESWARM_SECRET: "the run secret, 64 hex digits: python3 -c 'import secrets; print(secrets.token_hex(32))'"
  SWARM_UID: "optional (1000): owner of the files the coordinator writes to ./runs, i.e. id -u"
  SWARM_GID: "optional (1000): their group, i.e. id -g"

services:
  router:
    build: .
    image: lieswarm:latest
    init: true
    command: ["router", "-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      # only this host can reach it; "7447:7447" to let agents on other hosts in (docs/deployment.md)
      - "127.0.0.1:7447:7447"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 2s
      timeout: 3s
      retries: 30

  world:
    build: .
    image: lieswarm:latest
    init: true
    command: ["world", "${SCENARIO:?see x-env}", "--run-id", "${RUN_ID:?see x-env}",
              "-m", "client", "-e", "tcp/router:7447", "--no-multicast-scouting"]
    environment:
      LIESWARM_SECRET: "${LIESWARM_SECRET:?see x-env}"
    volumes:
      - "./scenarios:/scenarios:ro"
    depends_on:
      router:
        condition: service_healthy

  agent-0:
    build: .
    image: lieswarm:latest
    init: true
    command: ["agent", "--id", "0", "${SCENARIO:?see x-env}", "--run-id", "${RUN_ID:?see x-env}",
              "-m", "client", "-e", "tcp/router:7447", "--no-multicast-scouting"]
    environment:
      LIESWARM_SECRET: "${LIESWARM_SECRET:?see x-env}"
    volumes:
      - "./scenarios:/scenarios:ro"
    depends_on:
      router:
        condition: service_healthy

  agent-1:
    build: .
    image: lieswarm:latest
    init: true
    command: ["agent", "--id", "1", "${SCENARIO:?see x-env}", "--run-id", "${RUN_ID:?see x-env}",
              "-m", "client", "-e", "tcp/router:7447", "--no-multicast-scouting"]
    environment:
      LIESWARM_SECRET: "${LIESWARM_SECRET:?see x-env}"
    volumes:
      - "./scenarios:/scenarios:ro"
    depends_on:
      router:
        condition: service_healthy

  agent-2:
    build: .
    image: lieswarm:latest
    init: true
    command: ["agent", "--id", "2", "${SCENARIO:?see x-env}", "--run-id", "${RUN_ID:?see x-env}",
              "-m", "client", "-e", "tcp/router:7447", "--no-multicast-scouting"]
    environment:
      LIESWARM_SECRET: "${LIESWARM_SECRET:?see x-env}"
    volumes:
      - "./scenarios:/scenarios:ro"
    depends_on:
      router:
        condition: service_healthy

  agent-3:
    build: .
    image: lieswarm:latest
    init: true
    command: ["agent", "--id", "3", "${SCENARIO:?see x-env}", "--run-id", "${RUN_ID:?see x-env}",
              "-m", "client", "-e", "tcp/router:7447", "--no-multicast-scouting"]
    environment:
      LIESWARM_SECRET: "${LIESWARM_SECRET:?see x-env}"
    volumes:
      - "./scenarios:/scenarios:ro"
    depends_on:
      router:
        condition: service_healthy

  # Spawns nothing (--external): waits for the world's and the 4 agents' ready tokens, starts them, records
  # world/tick + agent/*/state, stops them, writes ./runs/<RUN_ID>/. --zenoh-topology router: a client of the
  # router, like the others (no listening socket of its own). Live faults while it runs (docs/deployment.md):
  #   docker compose run --rm --no-deps coordinator fail 1-2 --for 5s -e tcp/router:7447 --run <RUN_ID>
  coordinator:
    build: .
    image: lieswarm:latest
    init: true
    user: "${SWARM_UID:-1000}:${SWARM_GID:-1000}"
    command: ["run", "${SCENARIO:?see x-env}", "--external", "--zenoh-topology", "router",
              "--run-id", "${RUN_ID:?see x-env}", "-e", "tcp/router:7447", "--out", "/work/runs/${RUN_ID:?see x-env}"]
    environment:
      LIESWARM_SECRET: "${LIESWARM_SECRET:?see x-env}"
    volumes:
      - "./runs:/work/runs"
      - "./scenarios:/scenarios:ro"
    # SIGTERM (docker compose stop) stops the run cleanly; give it time to write summary.json and the recording
    stop_grace_period: 30s
    depends_on:
      router:
        condition: service_healthy
      world:
        condition: service_started
      agent-0:
        condition: service_started
      agent-1:
        condition: service_started
      agent-2:
        condition: service_started
      agent-3:
        condition: service_started
