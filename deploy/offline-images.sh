#!/usr/bin/env bash
# Make, on a machine that cannot reach an image registry, the images deploy/Dockerfile and
# deploy/docker-compose.yml would otherwise pull:
#
#   deploy/offline-images.sh [--suite SUITE] [--mirror URL] [--no-pull]
#
#   1. the Python base (the Dockerfile's BASE_IMAGE default, python:3.11.11-slim-bookworm): a minimal
#      Debian root filesystem from debootstrap (SUITE, default the host's: bookworm has Python 3.11)
#      with python3, pip, venv, python-is-python3 and ca-certificates, the host's CA certificates
#      (/usr/local/share/ca-certificates/*.crt) trusted, Debian's pip guard (EXTERNALLY-MANAGED) removed;
#   2. the project image fcp:0.1.0 (deploy/Dockerfile on that base), which the router stand-in needs;
#   3. the router (the compose file's eclipse/zenoh:1.10.2): the project image running `fcp router`
#      with the same arguments (`-c /zenoh/router.json5`), config files and port (7447). It is a
#      stand-in, labelled fcp.offline-standin=true; `docker rmi` it once the registry is reachable.
#
# Idempotent, one run at a time (a second waits for the first): an image that already exists is kept;
# one that can be pulled is pulled (--no-pull: never try). Needs root (debootstrap, chroot), docker and,
# for step 1, debootstrap
# (apt-get install debootstrap). FCP_BASE_IMAGE / FCP_ROUTER_IMAGE name other tags, as in compose.
# Build arguments for pip (PIP_INDEX_URL, PIP_EXTRA_INDEX_URL, PIP_TRUSTED_HOST, HTTP(S)_PROXY,
# NO_PROXY) are passed on from the environment when set.
set -euo pipefail

PATH="$PATH:/usr/sbin:/sbin"  # debootstrap and chroot live there
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"
suite="$(. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}")"
suite="${suite:-bookworm}"
mirror="http://deb.debian.org/debian"
pull=1

while [[ $# -gt 0 ]]; do
    case "$1" in
        --suite) suite="$2"; shift 2 ;;
        --mirror) mirror="$2"; shift 2 ;;
        --no-pull) pull=0; shift ;;
        -h|--help) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "offline-images.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done

say() { echo "offline-images.sh: $*" >&2; }
die() { say "$*"; exit 1; }
# One run at a time: another one (.ci/run makes the images in the background while the tests start, and the
# containers test calls this too) waits here for the first, then finds the images made.
exec 9>"${TMPDIR:-/tmp}/fcp-offline-images.lock"
flock 9
command -v docker >/dev/null || die "docker not found (apt-get install docker.io)"
docker info >/dev/null 2>&1 || die "no docker engine answers (start one: dockerd --storage-driver=overlay2 &)"

# The defaults the Dockerfile and the compose file carry, so a changed pin is followed here.
default_base="$(sed -n 's/^ARG BASE_IMAGE=\(.*\)$/\1/p' "$here/Dockerfile" | head -n1)"
default_router="$(sed -n 's/^ *image: *\${FCP_ROUTER_IMAGE:-\([^}]*\)}.*$/\1/p' "$here/docker-compose.yml" | head -n1)"
fcp_image="$(sed -n 's/^ *image: *\(fcp:[^ ]*\)$/\1/p' "$here/docker-compose.yml" | head -n1)"
[[ -n "$default_base" && -n "$default_router" && -n "$fcp_image" ]] \
    || die "cannot read BASE_IMAGE from deploy/Dockerfile or the images from deploy/docker-compose.yml"
base="${FCP_BASE_IMAGE:-$default_base}"
router="${FCP_ROUTER_IMAGE:-$default_router}"

build_args=()
for var in PIP_INDEX_URL PIP_EXTRA_INDEX_URL PIP_TRUSTED_HOST HTTP_PROXY HTTPS_PROXY NO_PROXY \
           http_proxy https_proxy no_proxy; do
    [[ -n "${!var:-}" ]] && build_args+=(--build-arg "$var")
done

have() { docker image inspect "$1" >/dev/null 2>&1; }
pulled() { [[ $pull -eq 1 ]] && timeout 120 docker pull -q "$1" >/dev/null 2>&1; }  # a dropped route hangs

cleanup_rootfs() {  # a failed debootstrap may leave /proc or /sys mounted inside: never delete through them
    local mnt
    for mnt in $(awk -v d="$1/" 'index($2, d) == 1 {print $2}' /proc/mounts | sort -r); do
        umount -l "$mnt" 2>/dev/null || true
    done
    rm -rf --one-file-system "$1"
}

make_base() {
    command -v debootstrap >/dev/null || die "debootstrap not found (apt-get install debootstrap)"
    [[ $EUID -eq 0 ]] || die "debootstrap needs root"
    local tmp rootfs pyver
    tmp="$(mktemp -d /var/tmp/fcp-base.XXXXXX)"
    trap 'cleanup_rootfs "'"$tmp"'"' EXIT
    rootfs="$tmp/rootfs"
    say "debootstrap $suite from $mirror into $rootfs"
    # Two stages, so that dpkg in the second skips its fsync per file (an image needs no crash safety):
    # the download and unpack of the first stage, then the configuration inside the new root.
    local include=python3,python3-pip,python3-venv,python-is-python3,ca-certificates
    debootstrap --foreign --variant=minbase --include="$include" "$suite" "$rootfs" "$mirror" \
        >"$tmp/debootstrap.log" 2>&1 \
        || { tail -n 20 "$tmp/debootstrap.log" >&2; die "debootstrap failed (log above)"; }
    echo force-unsafe-io >"$rootfs/etc/dpkg/dpkg.cfg.d/fcp-unsafe-io"
    chroot "$rootfs" /debootstrap/debootstrap --second-stage >>"$tmp/debootstrap.log" 2>&1 \
        || { tail -n 20 "$tmp/debootstrap.log" >&2; die "debootstrap --second-stage failed (log above)"; }
    rm -f "$rootfs/etc/dpkg/dpkg.cfg.d/fcp-unsafe-io"
    # The host's CAs: a TLS-intercepting proxy on this network must be trusted by pip inside a build.
    shopt -s nullglob
    local crts=(/usr/local/share/ca-certificates/*.crt)
    shopt -u nullglob
    if [[ ${#crts[@]} -gt 0 ]]; then
        cp "${crts[@]}" "$rootfs/usr/local/share/ca-certificates/"
    fi
    chroot "$rootfs" update-ca-certificates >/dev/null
    rm -f "$rootfs"/usr/lib/python3*/EXTERNALLY-MANAGED
    # Small image: no package lists, caches, docs or locales (an image layer never shrinks later).
    chroot "$rootfs" apt-get clean
    rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/*.bin "$rootfs"/var/log/*.log \
        "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* \
        "$rootfs"/usr/share/locale/* "$rootfs"/tmp/* "$rootfs"/root/.cache
    pyver="$(chroot "$rootfs" python3 -c 'import sys; print("%d.%d.%d" % sys.version_info[:3])')"
    say "importing $base (Debian $suite, Python $pyver)"
    tar -C "$rootfs" --numeric-owner --one-file-system -c . | docker import \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change "LABEL fcp.offline-standin=true fcp.debian-suite=$suite fcp.python=$pyver" \
        --change 'CMD ["python3"]' \
        - "$base" >/dev/null
    cleanup_rootfs "$tmp"
    trap - EXIT
}

make_router() {
    # The eclipse/zenoh image's entrypoint is zenohd and the compose file passes `-c FILE`;
    # `fcp router -c FILE` takes the same flag and listens where the file says.
    say "building $router (a stand-in: $fcp_image running fcp router)"
    docker build -q -t "$router" --label fcp.offline-standin=true --build-arg "FCP_IMAGE=$fcp_image" - >/dev/null <<'EOF'
ARG FCP_IMAGE
FROM ${FCP_IMAGE}
EXPOSE 7447
ENTRYPOINT ["fcp", "router"]
CMD ["-c", "/zenoh/router.json5"]
EOF
}

if have "$base"; then
    say "$base exists"
elif pulled "$base"; then
    say "$base pulled"
else
    make_base
fi

if have "$router"; then
    say "$router exists"
elif pulled "$router"; then
    say "$router pulled"
else
    if ! have "$fcp_image"; then
        say "building $fcp_image"
        docker build -q -f "$here/Dockerfile" -t "$fcp_image" "${build_args[@]}" "$root" >/dev/null
    fi
    make_router
fi
say "ready: $base, $router"
