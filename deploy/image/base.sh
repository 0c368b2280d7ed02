#!/usr/bin/env bash
# A base image for deploy/Dockerfile made on this machine, for `make image-test` where no image registry
# is reachable: Debian bookworm by debootstrap (its CPython 3.11), `python` and `pip` on PATH from a
# virtual environment at /opt/python as the official python image has them. Reused when it exists.
#   deploy/image/base.sh [TAG]      (default sesa-base:bookworm; needs root, debootstrap and a Docker engine)
set -euo pipefail
tag="${1:-sesa-base:bookworm}"
docker=${DOCKER:-docker}
if $docker image inspect "$tag" >/dev/null 2>&1; then
    echo "$tag: already there"; exit 0
fi
root=$(mktemp -d /tmp/sesa-base.XXXXXX)
trap 'rm -rf "$root"' EXIT
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$root" \
    http://deb.debian.org/debian
chroot "$root" env -i PATH=/usr/bin:/bin python3 -m venv /opt/python
# a current pip, and setuptools >= 68 (pyproject's build requirement), fetched by this host's pip
python3 -m pip download -q -d "$root/tmp/wheels" "pip>=24" "setuptools>=68"
chroot "$root" env -i PATH=/usr/bin:/bin /opt/python/bin/pip install -q --no-cache-dir --no-index --find-links /tmp/wheels --upgrade pip setuptools
rm -rf "$root/tmp/wheels"
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin
tar -C "$root" -c . | $docker import \
    --change 'ENV PATH=/opt/python/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' --change 'CMD ["python3"]' - "$tag"
echo "$tag: built"
