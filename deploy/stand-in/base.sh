#!/usr/bin/env bash
# Build the local stand-in for the python:3.11-slim-bookworm base image where no container registry
# can be reached: a Debian bookworm root file system from Debian's own archive (mmdebstrap), the same
# suites as the official image (bookworm, bookworm-updates, bookworm-security), imported and tagged.
# The official image's Python is 3.11 from python.org in /usr/local; this one is Debian's 3.11 in
# /usr — the Dockerfile uses only `python3`, `python3 -m venv` and `pip`, which both have.
#   deploy/stand-in/base.sh [TAG...]      (default tags: python:3.11-slim-bookworm python:3.11-slim)
set -euo pipefail
tags=("$@")
[ ${#tags[@]} -gt 0 ] || tags=(python:3.11-slim-bookworm python:3.11-slim)
command -v mmdebstrap >/dev/null || { echo "base.sh: mmdebstrap is missing (apt-get install mmdebstrap)" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mmdebstrap --quiet --variant=minbase \
  --include=python3,python3-pip,python3-venv,python-is-python3,ca-certificates \
  --aptopt='APT::Install-Recommends "false"' \
  --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-exclude=/usr/share/man/*' \
  --dpkgopt='path-exclude=/usr/share/locale/*' \
  bookworm "$work/rootfs.tar" \
  "deb http://deb.debian.org/debian bookworm main" \
  "deb http://deb.debian.org/debian bookworm-updates main" \
  "deb http://deb.debian.org/debian-security bookworm-security main"
docker import \
  --change 'ENV LANG=C.UTF-8' \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'CMD ["python3"]' \
  --message "resight stand-in for ${tags[0]} (mmdebstrap bookworm minbase + python3)" \
  "$work/rootfs.tar" "${tags[0]}" >/dev/null
for t in "${tags[@]:1}"; do docker tag "${tags[0]}" "$t"; done
echo "stand-in base image: ${tags[*]} ($(docker image inspect -f '{{.Size}}' "${tags[0]}" | awk '{printf "%.0f MB", $1/1e6}'))"
