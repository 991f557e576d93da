#!/usr/bin/env bash
# Start the local services the tests use, when they are not running already:
# PostgreSQL (127.0.0.1:5432) for the store and service tests, NATS with JetStream
# (127.0.0.1:4222) and Mosquitto (127.0.0.1:1883) for the broker transports.
# Tests that need a broker to fail start their own instances on their own ports.
set -euo pipefail

port_up() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
pg_up() { pg_isready -q -h 127.0.0.1 -p 5432 2>/dev/null; }
wait_for() { for _ in $(seq 1 30); do "$@" && return 0; sleep 1; done; return 1; }

if ! pg_up; then
  if command -v pg_ctlcluster >/dev/null 2>&1 && [ -d /etc/postgresql ]; then
    echo "starting PostgreSQL"
    pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -n1)" main start || true
  fi
  wait_for pg_up || true
fi
if pg_up; then
  echo "PostgreSQL is up on 127.0.0.1:5432"
else
  echo "PostgreSQL is not reachable on 127.0.0.1:5432; the store tests will fail" >&2
fi

if ! port_up 4222; then
  if command -v nats-server >/dev/null 2>&1; then
    echo "starting NATS (JetStream)"
    mkdir -p /var/lib/nats-server
    start-stop-daemon --start --oknodo --background --exec "$(command -v nats-server)" -- \
      -a 127.0.0.1 -p 4222 -js -sd /var/lib/nats-server -l /var/log/nats-server.log || true
  fi
  wait_for port_up 4222 || true
fi
if port_up 4222; then echo "NATS is up on 127.0.0.1:4222"; else
  echo "NATS is not reachable on 127.0.0.1:4222; the NATS tests will fail" >&2; fi

if ! port_up 1883; then
  if command -v mosquitto >/dev/null 2>&1; then
    echo "starting Mosquitto"
    mosquitto -d -c /etc/mosquitto/mosquitto.conf || true
  fi
  wait_for port_up 1883 || true
fi
if port_up 1883; then echo "Mosquitto is up on 127.0.0.1:1883"; else
  echo "Mosquitto is not reachable on 127.0.0.1:1883; the MQTT tests will fail" >&2; fi
