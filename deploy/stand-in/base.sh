#!/usr/bin/env bash
# Build the local stand-ins for the base images where no container registry can be reached: Debian
# bookworm root file systems from Debian's own archive (mmdebstrap), the same suites as the official
# image (bookworm, bookworm-updates, bookworm-security), imported and tagged.
#   deploy/stand-in/base.sh [build|runtime] [TAG...]
#   build    (default tags python:3.11-slim-bookworm python:3.11-slim): Python with pip and venv, what
#            deploy/Dockerfile's builder stage needs (and the stand-in router's image)
#   runtime  (default tag resight/python-runtime:3.11-bookworm): Python alone — no pip, no venv, no
#            setuptools — the base of every service's image (deploy/Dockerfile's RUNTIME_IMAGE); its
#            interpreter is the build image's (/usr/bin/python3, Debian's 3.11), so the venvs made there run
# The official image's Python is 3.11 from python.org in /usr/local; these have Debian's 3.11 in /usr —
# the Dockerfile uses only `python3`, `python3 -m venv` and `pip`, which the build image has.
set -euo pipefail
variant=${1:-build}
[ $# -gt 0 ] && shift
tags=("$@")
case "$variant" in
  build)
    include=python3,python3-pip,python3-venv,python-is-python3,ca-certificates,usr-is-merged
    [ ${#tags[@]} -gt 0 ] || tags=(python:3.11-slim-bookworm python:3.11-slim) ;;
  runtime)
    include=python3,python-is-python3,ca-certificates,usr-is-merged
    [ ${#tags[@]} -gt 0 ] || tags=(resight/python-runtime:3.11-bookworm) ;;
  *) echo "usage: base.sh [build|runtime] [TAG...]" >&2; exit 2 ;;
esac
# usr-is-merged: the merged /usr that mmdebstrap makes, declared (init-system-helpers needs usrmerge or it);
# the usrmerge that mmdebstrap used to make it, and the whole of Perl it brought (≈ 50 MB), purged after:
# nothing in the image needs either (perl-base, which dpkg and debconf use, stays)
command -v mmdebstrap >/dev/null || { echo "base.sh: mmdebstrap is missing (apt-get install mmdebstrap)" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mmdebstrap --quiet --variant=minbase --include="$include" \
  --aptopt='APT::Install-Recommends "false"' \
  --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-exclude=/usr/share/man/*' \
  --dpkgopt='path-exclude=/usr/share/locale/*' \
  --customize-hook='chroot "$1" apt-get purge -y -q usrmerge libfile-find-rule-perl libnumber-compare-perl libtext-glob-perl perl libperl5.36 perl-modules-5.36 >/dev/null' \
  bookworm "$work/rootfs.tar" \
  "deb http://deb.debian.org/debian bookworm main" \
  "deb http://deb.debian.org/debian bookworm-updates main" \
  "deb http://deb.debian.org/debian-security bookworm-security main"
docker import \
  --change 'ENV LANG=C.UTF-8' \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'CMD ["python3"]' \
  --message "resight stand-in for ${tags[0]} (mmdebstrap bookworm minbase + ${include//,/ })" \
  "$work/rootfs.tar" "${tags[0]}" >/dev/null
for t in "${tags[@]:1}"; do docker tag "${tags[0]}" "$t"; done
echo "stand-in base image: ${tags[*]} ($(docker image inspect -f '{{.Size}}' "${tags[0]}" | awk '{printf "%.0f MB", $1/1e6}'))"
