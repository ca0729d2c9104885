#!/usr/bin/env bash
# Runs Schemathesis (PyPI `schemathesis`, CLI `st`) against a live `rigidity serve`, with every
# check, bounded in time. Starts the server on a free port with a fresh database and stops it.
#
#   pip install schemathesis && scripts/schemathesis.sh [BINARY] [MAX_EXAMPLES] [SECONDS]
#
# Defaults: target/release/rigidity, 30 examples per operation, 600 s in all.
#
# `positive_data_acceptance` is excluded: it expects every schema-valid request to be
# accepted, but a 422 here means what JSON Schema cannot say (a mesh id that does not
# exist, clusters above the vertex count, frame times that do not increase, a multipart
# body that is not PLY). Every other check runs.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${1:-target/release/rigidity}
EXAMPLES=${2:-30}
LIMIT=${3:-600}
command -v st >/dev/null || { echo "schemathesis is required: pip install schemathesis" >&2; exit 1; }
TMP=$(mktemp -d)
OUT="$TMP/server.out"
# The spec declares bearer auth on every /v1 route: serve with a key and give it to
# Schemathesis, whose auth checks then send none or a wrong one and expect 401.
KEY="st-$(od -An -tx1 -N16 /dev/urandom | tr -d ' \n')"
RIGIDITY_API_KEYS="schemathesis:$KEY" RIGIDITY_LOG=warn \
  "$BIN" serve --bind 127.0.0.1:0 --database "$TMP/st.sqlite3" --workers 1 >"$OUT" &
PID=$!
trap 'kill "$PID" 2>/dev/null || true; wait "$PID" 2>/dev/null || true; rm -rf "$TMP"' EXIT
for _ in $(seq 1 100); do
  grep -q '^listening on ' "$OUT" && break
  sleep 0.1
done
URL=$(sed -n 's/^listening on //p' "$OUT" | head -n 1)
[ -n "$URL" ] || { echo "the server did not start" >&2; exit 1; }
echo "== schemathesis against $URL"
PYTHONPATH="$PWD/scripts${PYTHONPATH:+:$PYTHONPATH}" SCHEMATHESIS_HOOKS=st_hooks \
  timeout "$LIMIT" st run "$URL/openapi.json" --url "$URL" --checks all \
  --header "Authorization: Bearer $KEY" \
  --exclude-checks positive_data_acceptance \
  --max-examples "$EXAMPLES" --request-timeout 30 --generation-deterministic
