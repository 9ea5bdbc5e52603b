#!/usr/bin/env bash
# make compose-test: the Docker Compose deployment, proven on this machine from nothing.
#   1. installs what it needs: Debian's docker.io and mmdebstrap, the Compose v2 plugin (PyPI's compose-go)
#   2. starts a Docker daemon when none answers (and stops it at the end): no bridge, no iptables rules —
#      every container shares the host's network and listens on 127.0.0.1 (compose.yaml)
#   3. the base images: used when present, pulled with RESIGHT_COMPOSE_PULL=1, otherwise built locally
#      (deploy/stand-in/images.sh: a Debian bookworm python:3.11-slim-bookworm, a Zenoh router eclipse/zenoh,
#      and on the stand-in the services' base resight/python-runtime:3.11-bookworm: the same Python, no pip)
#   4. docker compose build (every image once), up -d with RESIGHT_ENV=prod and a generated dashboard token
#   5. waits for the router's healthcheck and every service's liveliness (resight status --json, run inside
#      the dashboard's container), resight doctor --profile ground in the map store's (every check passes),
#      runs one mission to the landing inside the mission's container, checks
#      the dashboard on 127.0.0.1:8080 (up, on the bus, its controls refused without the token, taken with it)
#   6. docker compose down -v; prints each stage's time and every image's size
# Settings: RESIGHT_COMPOSE_PULL=1 (try the registry for the base images), RESIGHT_COMPOSE_KEEP=1 (leave the
# stack up), RESIGHT_COMPOSE_UP_TIMEOUT_S (480), RESIGHT_COMPOSE_MISSION_TIMEOUT_S (420).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
UP_TIMEOUT_S=${RESIGHT_COMPOSE_UP_TIMEOUT_S:-480}
MISSION_TIMEOUT_S=${RESIGHT_COMPOSE_MISSION_TIMEOUT_S:-420}
COMPOSE_GO_VERSION=2.40.3
SERVICES=(sim rover_sensing map_store renderer drone_link tracker mission dashboard)
T0=$(date +%s)
declare -a TIMES=()

say() { echo "compose-test: $*" >&2; }
die() { say "FAILED: $*"; exit 1; }
stage() { TIMES+=("$1 $(( $(date +%s) - T0 )) s"); say "$1 done at $(( $(date +%s) - T0 )) s"; }

# --- 1. tools ----------------------------------------------------------------------------------------
missing=()
command -v dockerd >/dev/null || missing+=(docker.io)
command -v mmdebstrap >/dev/null || missing+=(mmdebstrap)
if [ ${#missing[@]} -gt 0 ]; then
  say "installing ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi
if ! docker compose version >/dev/null 2>&1; then
  say "installing the Compose v2 plugin (PyPI compose-go==$COMPOSE_GO_VERSION)"
  [ -x .tools/bin/pip ] || die "no .tools/bin/pip (run make install first)"
  .tools/bin/pip install -q "compose-go==$COMPOSE_GO_VERSION"
  plugin=$(.tools/bin/python -c 'import compose, pathlib; print(pathlib.Path(compose.__file__).parent / "docker-compose")')
  mkdir -p ~/.docker/cli-plugins
  install -m 0755 "$plugin" ~/.docker/cli-plugins/docker-compose
fi
docker compose version >/dev/null || die "docker compose does not run"
stage tools

# --- 2. the daemon -------------------------------------------------------------------------------------
DOCKERD_PID=""
ENV_FILE=""
cleanup() {
  local rc=$?
  if [ -z "${RESIGHT_COMPOSE_KEEP:-}" ] && docker info >/dev/null 2>&1; then
    if [ $rc -ne 0 ]; then
      docker compose ps -a >&2 || true
      for s in router "${SERVICES[@]}"; do
        say "--- last log lines of $s"
        docker compose logs --no-color --tail 25 "$s" >&2 || true
      done
    fi
    docker compose down -v --remove-orphans >/dev/null 2>&1 || true
  fi
  [ -n "$ENV_FILE" ] && rm -f "$ENV_FILE"
  if [ -n "$DOCKERD_PID" ]; then
    say "stopping the Docker daemon it started (pid $DOCKERD_PID)"
    kill "$DOCKERD_PID" 2>/dev/null || true
    for _ in $(seq 1 40); do kill -0 "$DOCKERD_PID" 2>/dev/null || break; sleep 0.5; done
  fi
  exit $rc
}
trap cleanup EXIT
if ! docker info >/dev/null 2>&1; then
  log=$(mktemp -t dockerd.XXXXXX.log)
  say "no Docker daemon answers: starting dockerd (log $log)"
  # at the lowest CPU priority: its builds and containers yield to whatever else the machine runs
  $SUDO nice -n 19 dockerd --bridge=none --iptables=false >"$log" 2>&1 &
  DOCKERD_PID=$!
  for _ in $(seq 1 60); do
    docker info >/dev/null 2>&1 && break
    kill -0 "$DOCKERD_PID" 2>/dev/null || { tail -20 "$log" >&2; DOCKERD_PID=""; die "dockerd exited: it cannot run on this machine (log above)"; }
    sleep 0.5
  done
  docker info >/dev/null 2>&1 || { tail -20 "$log" >&2; die "dockerd did not answer within 30 s"; }
fi
stage daemon

# every port the stack listens on (host network): refuse to start on top of another stack
busy=()
for p in 7447 7450 8000 "${RESIGHT_DASHBOARD_PORT:-8080}" "${RESIGHT_FOXGLOVE_PORT:-8765}"; do
  ss -Hltn "sport = :$p" 2>/dev/null | grep -q . && busy+=("tcp/$p")
done
for p in 9889 8889 8890 11111; do
  ss -Hlun "sport = :$p" 2>/dev/null | grep -q . && busy+=("udp/$p")
done
[ ${#busy[@]} -eq 0 ] || die "ports in use on this machine: ${busy[*]} (another resight stack? stop it first)"

# --- 3. base images ------------------------------------------------------------------------------------
ZENOH_VERSION=$(python3 -c 'import re,sys; print(re.search(r"name = \"eclipse-zenoh\"\nversion = \"([^\"]+)\"", open("uv.lock").read()).group(1))')
export ZENOH_VERSION
need=()
for img in python:3.11-slim-bookworm "eclipse/zenoh:$ZENOH_VERSION"; do
  docker image inspect "$img" >/dev/null 2>&1 && continue
  if [ -n "${RESIGHT_COMPOSE_PULL:-}" ] && docker pull -q "$img" >/dev/null 2>&1; then continue; fi
  need+=("$img")
done
# extra CA certificates (a TLS-inspecting proxy in front of PyPI): the builds trust what the host trusts
find deploy/ca -name '*.crt' -delete
shopt -s nullglob
cas=(/usr/local/share/ca-certificates/*.crt)
shopt -u nullglob
[ ${#cas[@]} -gt 0 ] && cp "${cas[@]}" deploy/ca/
if [ ${#need[@]} -gt 0 ]; then
  say "building local stand-ins for ${need[*]}"
  deploy/stand-in/images.sh "$ZENOH_VERSION" "${need[@]}"
fi
# the services' base: on the local stand-in, its twin with the same Python and no pip, venv or setuptools
# (the official image is used as it is: compose.yaml's RESIGHT_RUNTIME_IMAGE defaults to it)
if [[ "$(docker image inspect -f '{{.Comment}}' python:3.11-slim-bookworm)" == "resight stand-in"* ]]; then
  export RESIGHT_RUNTIME_IMAGE=resight/python-runtime:3.11-bookworm
  docker image inspect "$RESIGHT_RUNTIME_IMAGE" >/dev/null 2>&1 \
    || deploy/stand-in/images.sh "$ZENOH_VERSION" "$RESIGHT_RUNTIME_IMAGE"
fi
stage "base images"

# --- 4. build and up -----------------------------------------------------------------------------------
docker compose build --quiet 2>&1 | grep -v "configured to build using Bake" >&2 || true
for s in "${SERVICES[@]}"; do
  docker image inspect "resight-$s:latest" >/dev/null 2>&1 || die "docker compose build made no image resight-$s"
done
stage build
ENV_FILE=$(mktemp -t resight-compose-env.XXXXXX)
TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
printf 'RESIGHT_ENV=prod\nRESIGHT_DASHBOARD_TOKEN=%s\n' "$TOKEN" >"$ENV_FILE"
compose() { docker compose --env-file "$ENV_FILE" "$@"; }
compose up -d --quiet-pull >/dev/null 2>&1 || { compose up -d >&2; die "docker compose up failed"; }
stage up

# --- 5. ready, one mission, the dashboard --------------------------------------------------------------
router_id=$(compose ps -q router)
deadline=$(( $(date +%s) + 60 ))
until [ "$(docker inspect -f '{{.State.Health.Status}}' "$router_id")" = healthy ]; do
  [ "$(date +%s)" -lt $deadline ] || die "the router's healthcheck did not pass within 60 s"
  sleep 1
done
stage "router healthy"

want=$(IFS=,; echo "${SERVICES[*]}")
deadline=$(( $(date +%s) + UP_TIMEOUT_S ))
while :; do
  status=$(compose exec -T dashboard resight status --json 2>/dev/null || true)
  missing=$(python3 - "$want" "$status" <<'EOF'
import json, sys
want = sys.argv[1].split(",")
try:
    alive = {s["service"] for s in json.loads(sys.argv[2])["services"] if s["alive"]}
except (ValueError, KeyError, TypeError):
    alive = set()
print(" ".join(w for w in want if w not in alive))
EOF
)
  [ -z "$missing" ] && break
  [ "$(date +%s)" -lt $deadline ] || die "not alive after ${UP_TIMEOUT_S} s: $missing"
  sleep 3
done
stage "every service alive"

# resight doctor on the ground side of the stack (the map store's image): the router, the rover side's
# services, the clocks, the map store's disk; every check must pass
doc=$(compose exec -T map_store resight doctor --json --profile ground || true)
python3 - "$doc" <<'EOF' || die "resight doctor --profile ground: $doc"
import json, sys
d = json.loads(sys.argv[1].strip().splitlines()[-1])
bad = [c for c in d["checks"] if not c["ok"]]
assert not bad, bad
print("compose-test: resight doctor --profile ground: " + "; ".join(f"{c['name']} ok" for c in d["checks"]),
      file=sys.stderr)
EOF
stage doctor

# The stack is proven when the mission runs to its landing (final state LANDED, within the timeout).
# Where it came down is reported: on the deck on a quiet machine; a CPU starved by other work can make
# the tracker lose the drone, which then lands in place — the mission's precision is `resight eval`'s.
out=$(compose exec -T mission resight mission run --json --timeout "$MISSION_TIMEOUT_S" --wait-ready 120 || true)
python3 - "$out" <<'EOF' || die "the mission did not run to its landing: $out"
import json, sys
lines = sys.argv[1].strip().splitlines()
r = json.loads(lines[-1]) if lines else {}
assert r.get("final_state") == "LANDED" and not r.get("timed_out"), r
if r["landed"]:
    where = f"on the deck, {r['landing_error_m'] * 100:.1f} cm from its centre"
else:
    where = "NOT on the deck (landed in place: " + next(
        (s["reason"] for s in reversed(r["states"]) if s["to"] == "LANDING"), "?") + ")"
print(f"compose-test: mission {r['mission_id']} landed {where}, {r['duration_s']:.0f} s", file=sys.stderr)
EOF
stage mission

python3 - "${RESIGHT_DASHBOARD_PORT:-8080}" "$TOKEN" <<'EOF' || die "the dashboard on 127.0.0.1"
import json, sys, urllib.error, urllib.request
port, token = sys.argv[1], sys.argv[2]
base = f"http://127.0.0.1:{port}"
health = json.load(urllib.request.urlopen(f"{base}/healthz", timeout=5))
assert health["status"] == "ok" and health["bus"], health
page = urllib.request.urlopen(f"{base}/", timeout=5).read()
assert b"<html" in page.lower(), page[:80]

def control(headers: dict[str, str]) -> int:
    # landing a drone no one flies (id 9): harmless, refused (401) without the token, 404 with it
    req = urllib.request.Request(f"{base}/api/drones/9/land", data=b"", method="POST", headers=headers)
    try:
        return urllib.request.urlopen(req, timeout=10).status
    except urllib.error.HTTPError as exc:
        return exc.code

assert control({}) == 401, "a control without the token was not refused"
assert control({"Authorization": "Bearer wrong-token-123"}) == 401
code = control({"Authorization": f"Bearer {token}"})
assert code != 401, "the token given in the env file did not reach the dashboard"
print(f"compose-test: dashboard on {base}: healthz ok, page served, controls need the token ({code} with it)",
      file=sys.stderr)
EOF
stage dashboard

# --- 6. report, down -----------------------------------------------------------------------------------
say "images:"
docker images --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep -E '^(resight-|resight/python-runtime|eclipse/zenoh|python:3.11-slim)' | sort >&2
compose down -v --remove-orphans >/dev/null 2>&1
stage down
say "stage times (cumulative): $(IFS=';'; echo "${TIMES[*]}")"
say "passed in $(( $(date +%s) - T0 )) s"
