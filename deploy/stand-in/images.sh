#!/usr/bin/env bash
# The base images compose.yaml and deploy/Dockerfile need, built here where no container registry can be
# reached (make compose-test calls it for those that are neither present nor pulled):
#   python:3.11-slim-bookworm (and python:3.11-slim)   base.sh build: Debian bookworm from Debian's archive
#   resight/python-runtime:<tag>                         base.sh runtime: the same Python without pip (services)
#   eclipse/zenoh:<version>                              zenoh/Dockerfile: the locked eclipse-zenoh as a router
#   deploy/stand-in/images.sh ZENOH_VERSION IMAGE...
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
zenoh_version=$1; shift
for img in "$@"; do
  case "$img" in
    python:3.11-slim*) "$here/base.sh" build ;;
    resight/python-runtime:*) "$here/base.sh" runtime "$img" ;;
    eclipse/zenoh:*)
      docker image inspect python:3.11-slim-bookworm >/dev/null 2>&1 || "$here/base.sh" build
      # host network: there is no container network (compose-test's daemon runs without a bridge)
      docker build --quiet --network host --build-arg "ZENOH_VERSION=$zenoh_version" \
        -f "$here/zenoh/Dockerfile" -t "$img" "$here/.." >/dev/null
      echo "stand-in router image: $img ($(docker image inspect -f '{{.Size}}' "$img" | awk '{printf "%.0f MB", $1/1e6}'))" ;;
    *) echo "images.sh: no stand-in for $img" >&2; exit 1 ;;
  esac
done
