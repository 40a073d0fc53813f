#!/usr/bin/env bash
# A throwaway PostgreSQL server for the tests: `start` prints shell assignments to eval
# (BALLBOT_LAB_TEST_PG, the SQLAlchemy URL the tests read, and BALLBOT_LAB_TEST_PG_DIR), `stop DIR`
# stops it and removes DIR. The server lives in a fresh temporary folder, listens on a Unix socket
# there only (no TCP port, so nothing clashes with another server), trusts local connections, and
# runs as a non-root user (PostgreSQL refuses root). Installs Debian's postgresql when missing and
# apt-get exists (CI runs as root on a fresh machine).
set -euo pipefail

find_bin() {
    local d
    for d in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r); do
        [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ] && { echo "$d"; return 0; }
    done
    command -v initdb >/dev/null 2>&1 && command -v pg_ctl >/dev/null 2>&1 && { dirname "$(command -v pg_ctl)"; return 0; }
    return 1
}

as_user() {  # run "$@" as the server's user ($PG_USER), or as ourselves when not root
    if [ "$(id -u)" = 0 ]; then runuser -u "$PG_USER" -- "$@"; else "$@"; fi
}

case "${1:-}" in
start)
    if ! bin=$(find_bin); then
        if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
            export DEBIAN_FRONTEND=noninteractive
            apt-get update -qq >&2 && apt-get install -y -qq --no-install-recommends postgresql >/dev/null
        fi
        bin=$(find_bin) || { echo "PostgreSQL not found and cannot be installed" >&2; exit 1; }
    fi
    PG_USER=$(id -un)
    if [ "$(id -u)" = 0 ]; then
        PG_USER=postgres
        id "$PG_USER" >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin "$PG_USER"
    fi
    dir=$(mktemp -d "${TMPDIR:-/tmp}/ballbot-pg.XXXXXX")
    chmod 755 "$dir"
    [ "$(id -u)" = 0 ] && chown "$PG_USER" "$dir"
    as_user "$bin/initdb" -D "$dir/data" -U ballbot --auth=trust --encoding=UTF8 --locale=C.UTF-8 >"$dir/initdb.log" 2>&1 \
        || { cat "$dir/initdb.log" >&2; exit 1; }
    # fsync off: a test server whose data is thrown away needs no durability, and runs faster.
    as_user "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 start \
        -o "-c listen_addresses='' -k $dir -c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=200" >/dev/null \
        || { cat "$dir/server.log" >&2; exit 1; }
    echo "export BALLBOT_LAB_TEST_PG='postgresql+psycopg://ballbot@/postgres?host=$dir'"
    echo "export BALLBOT_LAB_TEST_PG_DIR='$dir'"
    ;;
stop)
    dir=${2:?usage: $0 stop DIR}
    bin=$(find_bin)
    PG_USER=$(stat -c %U "$dir/data")
    as_user "$bin/pg_ctl" -D "$dir/data" -m immediate -w stop >/dev/null 2>&1 || true
    rm -rf "$dir"
    ;;
*)
    echo "usage: $0 start | stop DIR" >&2
    exit 2
    ;;
esac
