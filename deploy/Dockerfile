# The one rally image (CPU): learner, actor, game and monitor are its subcommands, picked by
# the container's command. It is assembled from a binary built on the host, not compiled here:
# deploy/build-images.sh fills the build context (deploy/build/) with the binary and the
# libtorch libraries it loads, copies this file there and runs `docker build deploy/build`.
FROM debian:bookworm-slim

# The libraries first: they are big and change only with torch, so this layer stays cached.
COPY lib/ /opt/rally/lib/
COPY rally /usr/local/bin/rally

# Fail the build, not the first container, when a library is missing or libtorch cannot run.
RUN if ldd /usr/local/bin/rally | grep 'not found'; then exit 1; fi \
    && rally doctor

# The run folder (checkpoints, metrics) is a volume; owned by the unprivileged user so that a
# fresh named volume, which copies this folder's ownership, is writable.
RUN mkdir -p /var/lib/rally && chown 10001:10001 /var/lib/rally
USER 10001:10001
WORKDIR /var/lib/rally
ENTRYPOINT ["rally"]
CMD ["--help"]
