# A rally cluster as a Docker Swarm stack: one learner on the node labelled rally.learner=true
# (its run volume with it), actors as a replicated service that `docker service scale` grows
# and shrinks while training goes on, each replica with its own game servers in its own
# process (`rally actor --local-games`). The bus is QUIC (TLS 1.3, UDP) with one user/password
# per role and zenoh's access control (deploy/zenoh-acl.json5). docs/deploy.md, "Docker
# Swarm", says it all:
#
#   deploy/swarm-secrets.sh /root/rally-secrets                 # CA, certificate, passwords
#   docker node update --label-add rally.learner=true NODE
#   RALLY_SECRETS=/root/rally-secrets docker stack deploy -c deploy/stack.yml rally
#   docker service scale rally_actor=4
#   docker stack rm rally                                       # keeps the run volume
#
# Environment read when deploying (docker stack deploy substitutes it):
#   RALLY_SECRETS         folder made by deploy/swarm-secrets.sh (required)
#   RALLY_IMAGE           image on every node (default rally:latest; deploy/build-images.sh)
#   RALLY_ACTORS          actor replicas at deploy time (default 2)
#   RALLY_ACTOR_WORKERS   workers (and games) per replica (default 4)
#   RALLY_BUS_PORT        port the learner's node publishes for monitors (default 7447)
version: "3.8"

x-rally: &rally
  image: ${RALLY_IMAGE:-rally:latest}
  configs:
    - source: run
      target: /etc/rally/run.toml
      mode: 0444
  networks: [bus]

# A secret readable by the image's unprivileged user only, under /run/secrets/<name>.
x-secret: &secret
  uid: "10001"
  gid: "10001"
  mode: 0400

services:
  learner:
    <<: *rally
    hostname: learner
    environment:
      RUST_LOG: ${RUST_LOG:-warn,rally=info,rally_learner=info}
    command:
      - learner
      - --config=/etc/rally/run.toml
      - --listen=quic/0.0.0.0:7447
      - --zenoh-config=/run/secrets/zenoh-learner.json5
      - --run-dir=/var/lib/rally/run
    volumes:
      - run:/var/lib/rally
    secrets:
      - {<<: *secret, source: ca.pem}
      - {<<: *secret, source: learner.pem}
      - {<<: *secret, source: learner-key.pem}
      - {<<: *secret, source: zenoh-users.txt}
      - {<<: *secret, source: zenoh-learner.json5}
    # For monitors outside the swarm (rally monitor, the zenoh CLI), on the learner's node
    # only: host mode needs no routing mesh (and no IPVS in the kernel).
    ports:
      - target: 7447
        published: ${RALLY_BUS_PORT:-7447}
        protocol: udp
        mode: host
    # Healthy once the learner publishes its status on the bus (read with its own
    # credentials, over QUIC to itself: the certificate holds localhost).
    healthcheck:
      test: ["CMD", "rally", "monitor", "--config=/etc/rally/run.toml",
             "--connect=quic/localhost:7447", "--zenoh-config=/run/secrets/zenoh-learner.json5",
             "--once", "--timeout-s=10"]
      interval: 15s
      timeout: 45s
      retries: 3
      start_period: 30s
    # SIGTERM makes the learner write a checkpoint; give it time to.
    stop_grace_period: 60s
    deploy:
      replicas: 1
      # DNS round robin: `learner` resolves to the task itself, no virtual IP (so no IPVS).
      endpoint_mode: dnsrr
      placement:
        # The run volume is local to a node: the learner must come back where its run is.
        constraints: [node.labels.rally.learner == true]
      restart_policy:
        condition: on-failure
        delay: 5s
      # Never two learners at once: the old one stops (and checkpoints) before the new starts.
      update_config:
        parallelism: 1
        order: stop-first
        failure_action: rollback
        monitor: 60s

  actor:
    <<: *rally
    # Task templates: replica k is actor-k on the bus, with its own seeds. A task restarted
    # in slot k takes the name back.
    hostname: "actor-{{.Task.Slot}}"
    environment:
      RUST_LOG: ${RUST_LOG:-warn,rally=info,rally_actor=info}
      RALLY_ACTOR_SLOT: "{{.Task.Slot}}"
    # A shell only to put the slot into the arguments; exec leaves rally as PID 1, so SIGTERM
    # (scale down, update) reaches it and it stops cleanly.
    entrypoint: ["bash", "-c"]
    command:
      - >-
        exec rally actor --config=/etc/rally/run.toml
        --connect=quic/learner:7447 --zenoh-config=/run/secrets/zenoh-actor.json5
        --name=actor-$$RALLY_ACTOR_SLOT --seed=$$((RALLY_ACTOR_SLOT * 1000))
        --workers=${RALLY_ACTOR_WORKERS:-4} --envs-per-worker=1 --local-games
    secrets:
      - {<<: *secret, source: ca.pem}
      - {<<: *secret, source: zenoh-actor.json5}
    # Healthy while the learner lists this replica as alive (read with the actor's credentials).
    healthcheck:
      test:
        - CMD-SHELL
        - >-
          rally monitor --config=/etc/rally/run.toml --connect=quic/learner:7447
          --zenoh-config=/run/secrets/zenoh-actor.json5 --json --once --timeout-s=10
          | grep -q "\"actors_alive\":\[[^]]*\"actor-$$RALLY_ACTOR_SLOT\""
      interval: 30s
      timeout: 45s
      retries: 3
      start_period: 60s
    # SIGTERM: the workers stop, the actor says goodbye (its liveliness token goes at once).
    stop_grace_period: 30s
    deploy:
      mode: replicated
      replicas: ${RALLY_ACTORS:-2}
      restart_policy:
        condition: any
        delay: 5s
      # One replica at a time, stopped before its successor starts (two tasks of one slot
      # would share a name on the bus), the next only once this one has stayed up for 60 s.
      update_config:
        parallelism: 1
        delay: 10s
        order: stop-first
        failure_action: rollback
        monitor: 60s
      rollback_config:
        parallelism: 1
        order: stop-first

  # The newest policy on the held-out stages every [evaluator] every_minutes, on any node:
  # eval.csv, TensorBoard eval/*, checkpoints/best.safetensors and videos/ go to its own
  # volume (the run volume is the learner node's). It joins with the actors' credentials:
  # it may query the weights and put its own keys, never the learner's.
  evaluator:
    <<: *rally
    hostname: evaluator
    environment:
      RUST_LOG: ${RUST_LOG:-warn,rally=info,rally_evaluator=info}
    command:
      - evaluator
      - --config=/etc/rally/run.toml
      - --connect=quic/learner:7447
      - --zenoh-config=/run/secrets/zenoh-actor.json5
      - --run-dir=/var/lib/rally/evaluation
    volumes:
      - evaluation:/var/lib/rally
    secrets:
      - {<<: *secret, source: ca.pem}
      - {<<: *secret, source: zenoh-actor.json5}
    stop_grace_period: 30s
    deploy:
      replicas: 1
      restart_policy:
        condition: any
        delay: 5s

  # The learner's live status in the service's log, on demand:
  #   docker service scale rally_monitor=1 && docker service logs -f rally_monitor
  monitor:
    <<: *rally
    environment:
      RUST_LOG: warn
    command:
      - monitor
      - --config=/etc/rally/run.toml
      - --connect=quic/learner:7447
      - --zenoh-config=/run/secrets/zenoh-monitor.json5
    secrets:
      - {<<: *secret, source: ca.pem}
      - {<<: *secret, source: zenoh-monitor.json5}
    deploy:
      replicas: 0
      restart_policy:
        condition: on-failure
        delay: 5s

networks:
  bus:
    driver: overlay
    # `docker run --network rally_bus ...` may join it too (a one-off monitor).
    attachable: true

volumes:
  run:
  evaluation:

configs:
  run:
    file: ./stack.toml

secrets:
  ca.pem:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/ca.pem
  learner.pem:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/learner.pem
  learner-key.pem:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/learner-key.pem
  zenoh-users.txt:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/zenoh-users.txt
  zenoh-learner.json5:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/zenoh-learner.json5
  zenoh-actor.json5:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/zenoh-actor.json5
  zenoh-monitor.json5:
    file: ${RALLY_SECRETS:?set RALLY_SECRETS}/zenoh-monitor.json5
