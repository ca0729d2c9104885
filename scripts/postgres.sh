#!/usr/bin/env bash
# A throwaway PostgreSQL server for the tests and the drills: a fresh data directory, a free
# local port, run as an unprivileged user (as root: a system user `rigidity-pg`, created
# when missing), trust authentication on 127.0.0.1 only.
#
#   scripts/postgres.sh start DIR   starts it, prints its URL: postgres://rigidity@127.0.0.1:PORT/postgres
#                                   (again on a stopped DIR: the same data, the same port)
#   scripts/postgres.sh stop DIR    stops it (the data stay in DIR)
#
# Needs Debian's `postgresql` package (`.ci/run` installs it when missing).
set -euo pipefail
cmd=${1:?start or stop}
dir=${2:?a directory for the server}
bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)
if [ -z "$bin" ] || [ ! -x "$bin/initdb" ]; then
  echo "PostgreSQL is not installed (Debian: apt-get install postgresql)" >&2
  exit 1
fi
run=()
if [ "$(id -u)" -eq 0 ]; then
  # PostgreSQL refuses to run as root.
  id rigidity-pg >/dev/null 2>&1 ||
    useradd --system --no-create-home --shell /usr/sbin/nologin rigidity-pg
  run=(runuser -u rigidity-pg --)
fi
case "$cmd" in
  start)
    mkdir -p "$dir"
    dir=$(cd "$dir" && pwd)
    [ "$(id -u)" -eq 0 ] && chown rigidity-pg "$dir"
    if [ -f "$dir/port" ]; then
      port=$(cat "$dir/port")
    else
      port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
      "${run[@]}" "$bin/initdb" -D "$dir/data" -U rigidity --auth=trust -E UTF8 --locale=C \
        >"$dir/initdb.log" 2>&1 || { cat "$dir/initdb.log" >&2; exit 1; }
      echo "$port" >"$dir/port"
    fi
    # fsync off: a test server loses nothing it needs on a crash of the machine.
    "${run[@]}" "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
      -o "-p $port -k $dir -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=400" \
      start >/dev/null || { cat "$dir/server.log" >&2; exit 1; }
    echo "postgres://rigidity@127.0.0.1:$port/postgres"
    ;;
  stop)
    "${run[@]}" "$bin/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null
    ;;
  *)
    echo "usage: $0 start|stop DIR" >&2
    exit 2
    ;;
esac
