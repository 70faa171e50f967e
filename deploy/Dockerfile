# One runtime image with both binaries: `learner` (the training service) and `worker`.
#
# Built by deploy/build-image.sh, which stages the build context: bin/ (the two release binaries)
# and rootfs/ (the host's CA certificates, an empty /tmp and /runs, and for a scratch base the
# shared libraries `ldd` lists, nsswitch.conf, passwd and group). The default base is `scratch`, so
# the image builds with no registry at all; users with a registry can pass
# `--build-arg BASE=debian:bookworm-slim` (build-image.sh --base ...), and the script then stages
# no libraries, since the base image has them, but still the CA bundle, which that base lacks.
ARG BASE=scratch
FROM ${BASE}
COPY rootfs/ /
COPY bin/ /usr/local/bin/
ENV PATH=/usr/local/bin \
    RUST_LOG=info
# The run directory (checkpoints, metrics, summary) lives on a volume.
VOLUME ["/runs"]
# 50051: gRPC (workers, health, reflection); 8080: the dashboard.
EXPOSE 50051 8080
USER 65532:65532
ENTRYPOINT ["/usr/local/bin/learner"]
