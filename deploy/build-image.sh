#!/usr/bin/env bash
# Builds the wavebreak runtime image offline: no registry, no base image to pull.
#
#   deploy/build-image.sh [--tag wavebreak:latest] [--base scratch|IMAGE]
#                         [--profile image|release|dev] [--bin-dir DIR]
#
# It builds the `learner` and `worker` binaries with cargo (default: the `image` profile, the
# release build without debug info and symbols; or takes them from --bin-dir, as the tests do),
# stages them stripped of debug info with the shared libraries `ldd` lists (for a scratch base),
# and runs `docker build` on deploy/Dockerfile. Its size is in docs/benchmarks.md ("The runtime image").
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
top=$(cd "$here/.." && pwd)
tag=wavebreak:latest
base=scratch
profile=image
bin_dir=
while [ $# -gt 0 ]; do
    case "$1" in
        --tag) tag=$2; shift 2 ;;
        --base) base=$2; shift 2 ;;
        --profile) profile=$2; shift 2 ;;
        --bin-dir) bin_dir=$2; shift 2 ;;
        -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
        *) echo "build-image.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done

cd "$top"
if [ -n "$bin_dir" ]; then
    out=$bin_dir
    for b in learner worker; do
        [ -x "$out/$b" ] || { echo "build-image.sh: $out/$b is missing or not executable" >&2; exit 2; }
    done
elif [ "$profile" = release ] || [ "$profile" = image ]; then
    cargo build --profile "$profile" -p learner-cli -p worker --bins
    out=target/$profile
else
    cargo build -p learner-cli -p worker --bins
    out=target/debug
fi

ctx=$(mktemp -d)
trap 'rm -rf "$ctx"' EXIT
mkdir -p "$ctx/bin" "$ctx/rootfs/etc/ssl/certs" "$ctx/rootfs/tmp" "$ctx/rootfs/runs"
cp "$out/learner" "$out/worker" "$ctx/bin/"
# Line tables and symbols are most of a binary built with debug info (the release and dev
# profiles keep line tables for backtraces): the image carries the code alone.
if command -v strip >/dev/null; then
    strip --strip-debug "$ctx/bin/learner" "$ctx/bin/worker"
else
    echo "build-image.sh: warning: no strip on this host; the binaries keep their debug info" >&2
fi
chmod 1777 "$ctx/rootfs/tmp"
chmod 0777 "$ctx/rootfs/runs"
if [ "$base" = scratch ]; then
    # Every shared library the binaries load, at the same path, plus the dynamic loader.
    for lib in $(ldd "$out/learner" "$out/worker" | grep -oE '/[^ ]+\.so[^ ]*' | sort -u); do
        mkdir -p "$ctx/rootfs$(dirname "$lib")"
        cp -L "$lib" "$ctx/rootfs$lib"
    done
    # glibc >= 2.34 has the files and dns NSS modules built in; this says to use them.
    printf 'hosts: files dns\n' > "$ctx/rootfs/etc/nsswitch.conf"
    printf 'root:x:0:0::/:/nonexistent\nwavebreak:x:65532:65532::/runs:/nonexistent\n' > "$ctx/rootfs/etc/passwd"
    printf 'root:x:0:\nwavebreak:x:65532:\n' > "$ctx/rootfs/etc/group"
fi
# CA certificates on either base (debian:bookworm-slim has none: ca-certificates is not in it),
# the host's bundle at Debian's path. The binaries themselves trust only --tls-ca.
if [ -f /etc/ssl/certs/ca-certificates.crt ]; then
    cp /etc/ssl/certs/ca-certificates.crt "$ctx/rootfs/etc/ssl/certs/"
else
    echo "build-image.sh: warning: no /etc/ssl/certs/ca-certificates.crt on this host; the image has no CA bundle" >&2
fi
cp "$here/Dockerfile" "$ctx/Dockerfile"
docker build --build-arg "BASE=$base" -t "$tag" "$ctx"
echo "built $tag"
