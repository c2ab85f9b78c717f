# A rally cluster on one Docker host standing for three machines: a learner, two actor
# "machines" (5 and 4 workers) and their 9 game servers, wired by service names over zenoh
# (learner:7447) and TCP (game-*:9000). See docs/deploy.md.
#
#   deploy/build-images.sh                          # the image rally:latest
#   docker-compose -f deploy/docker-compose.yml up -d   # or: docker compose ...
#   docker-compose -f deploy/docker-compose.yml run --rm monitor
#   docker-compose -f deploy/docker-compose.yml down    # keeps the run volume: up resumes
#
# Networks stand for the machines: each actor shares a private network with its own games
# (which a remote machine would keep on loopback), and only the learner's zenoh port is on the
# shared `bus` network. Nothing is published on the Docker host.
version: "3.8"

x-rally: &rally
  image: ${RALLY_IMAGE:-rally:latest}
  restart: unless-stopped
  environment:
    RUST_LOG: ${RUST_LOG:-warn,rally=info,rally_learner=info,rally_actor=info}
  volumes:
    - ./compose.toml:/etc/rally/run.toml:ro

# A game server listens on all of its container's interfaces: it is reachable only on its
# machine's network. Healthy once its port accepts a connection.
x-game: &game
  <<: *rally
  command: ["game", "--listen", "0.0.0.0:9000", "--track", "coast"]
  healthcheck:
    test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/9000"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 5s

services:
  learner:
    <<: *rally
    # A learner whose budget is spent exits 0 and stays down (the others restart).
    restart: on-failure
    command:
      - learner
      - --config=/etc/rally/run.toml
      - --listen=tcp/0.0.0.0:7447
      - --run-dir=/var/lib/rally/run
    volumes:
      - ./compose.toml:/etc/rally/run.toml:ro
      - run:/var/lib/rally
    networks: [bus]
    # Healthy once the learner publishes its status on the bus.
    healthcheck:
      test: ["CMD", "rally", "monitor", "--config=/etc/rally/run.toml",
             "--connect=tcp/127.0.0.1:7447", "--once", "--timeout-s=10"]
      interval: 15s
      timeout: 45s
      retries: 3
      start_period: 20s
    # SIGTERM makes the learner write a checkpoint; give it time to.
    stop_grace_period: 60s

  actor-a:
    <<: *rally
    hostname: machine-a
    command:
      - actor
      - --config=/etc/rally/run.toml
      - --connect=tcp/learner:7447
      - --name=machine-a
      - --workers=5
      # One game per worker: the paper's 9 game instances on 2 machines.
      - --envs-per-worker=1
      - --seed=100
      - --game=game-a0:9000
      - --game=game-a1:9000
      - --game=game-a2:9000
      - --game=game-a3:9000
      - --game=game-a4:9000
    networks: [bus, machine-a]
    depends_on:
      learner: {condition: service_healthy}
      game-a0: {condition: service_healthy}
      game-a1: {condition: service_healthy}
      game-a2: {condition: service_healthy}
      game-a3: {condition: service_healthy}
      game-a4: {condition: service_healthy}
    healthcheck: &actor-health
      # Healthy while the learner lists this actor as alive.
      test: ["CMD-SHELL", "rally monitor --config=/etc/rally/run.toml --connect=tcp/learner:7447 --json --once --timeout-s=10 | grep -q '\"actors_alive\":\\[[^]]*\"'$$(cat /etc/hostname)'\"'"]
      interval: 30s
      timeout: 45s
      retries: 3
      start_period: 30s
    stop_grace_period: 30s

  actor-b:
    <<: *rally
    hostname: machine-b
    command:
      - actor
      - --config=/etc/rally/run.toml
      - --connect=tcp/learner:7447
      - --name=machine-b
      - --workers=4
      - --envs-per-worker=1
      - --seed=200
      - --game=game-b0:9000
      - --game=game-b1:9000
      - --game=game-b2:9000
      - --game=game-b3:9000
    networks: [bus, machine-b]
    depends_on:
      learner: {condition: service_healthy}
      game-b0: {condition: service_healthy}
      game-b1: {condition: service_healthy}
      game-b2: {condition: service_healthy}
      game-b3: {condition: service_healthy}
    healthcheck: *actor-health
    stop_grace_period: 30s

  # The newest policy on the held-out stages every [evaluator] every_minutes, as a machine of
  # its own would: eval.csv, TensorBoard eval/*, checkpoints/best.safetensors and videos/ go
  # into the run volume beside the learner's records. It only queries the learner's weights.
  evaluator:
    <<: *rally
    hostname: evaluator
    command:
      - evaluator
      - --config=/etc/rally/run.toml
      - --connect=tcp/learner:7447
      - --run-dir=/var/lib/rally/run
    volumes:
      - ./compose.toml:/etc/rally/run.toml:ro
      - run:/var/lib/rally
    networks: [bus]
    depends_on:
      learner: {condition: service_healthy}
    stop_grace_period: 30s

  game-a0: {<<: *game, networks: [machine-a]}
  game-a1: {<<: *game, networks: [machine-a]}
  game-a2: {<<: *game, networks: [machine-a]}
  game-a3: {<<: *game, networks: [machine-a]}
  game-a4: {<<: *game, networks: [machine-a]}
  game-b0: {<<: *game, networks: [machine-b]}
  game-b1: {<<: *game, networks: [machine-b]}
  game-b2: {<<: *game, networks: [machine-b]}
  game-b3: {<<: *game, networks: [machine-b]}

  # `docker-compose -f deploy/docker-compose.yml run --rm monitor`: the learner's live status.
  monitor:
    <<: *rally
    restart: "no"
    command: ["monitor", "--config=/etc/rally/run.toml", "--connect=tcp/learner:7447"]
    networks: [bus]
    profiles: [tools]

networks:
  bus:
    internal: true
  machine-a:
    internal: true
  machine-b:
    internal: true

volumes:
  run:
