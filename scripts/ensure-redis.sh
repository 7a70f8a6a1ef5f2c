#!/usr/bin/env bash
# Make sure redis-server is installed and a Redis answers at REDIS_URL (default redis://127.0.0.1:6379/0): start
# one on loopback if not.
set -euo pipefail
url=${REDIS_URL:-redis://127.0.0.1:6379/0}
hostport=${url#*://}; hostport=${hostport#*@}; hostport=${hostport%%/*}
host=${hostport%%:*}; port=${hostport##*:}; [ "$port" != "$host" ] || port=6379

ping() { timeout 2 bash -c "exec 3<>/dev/tcp/$host/$port && printf 'PING\r\n' >&3 && head -c 5 <&3" 2>/dev/null | grep -q PONG; }

# the binary is needed even when a Redis answers: the policy service's tests and `funcanon stack up` start their own
if ! command -v redis-server >/dev/null; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  echo "redis: installing redis-server"
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq redis-server
fi
if ping; then echo "redis: answering at $host:$port"; exit 0; fi
case "$host" in 127.0.0.1|localhost|::1) ;; *) echo "redis: nothing answers at $host:$port and it is not local" >&2; exit 1;; esac
redis-server --daemonize yes --bind 127.0.0.1 --port "$port" --save "" --appendonly no \
  --dir /tmp --logfile "/tmp/funcanon-redis-$port.log"
for _ in $(seq 50); do ping && { echo "redis: started at 127.0.0.1:$port"; exit 0; }; sleep 0.1; done
echo "redis: failed to start (see /tmp/funcanon-redis-$port.log)" >&2; exit 1
