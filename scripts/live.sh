#!/usr/bin/env bash
# `make live`: the live system on one machine. Simulates a small fleet on line 401, learns
# its base profiles, starts `busenergy serve` (embedded default: SQLite, HTTP ingest) and
# publishes the fleet's day to it at SPEED times real time, printing the URLs to open.
# Ctrl-C stops the publisher and then the service (running trips are stored).
set -euo pipefail
BIN=${BIN:-.venv/bin}
OUT=${OUT:-out/live}
LISTEN=${LISTEN:-127.0.0.1:8080}
SPEED=${SPEED:-20}
BUSES=${BUSES:-3}

mkdir -p "$OUT"
if [ ! -f "$OUT/sim/telemetry.csv" ]; then
  "$BIN/busenergy" simulate --out "$OUT/sim" --route 401 --buses "$BUSES" --days 2 --seed 11
fi
if [ ! -f "$OUT/live.sqlite" ]; then
  for r in 401-A 401-B; do
    "$BIN/busenergy" profile build --routes "$OUT/sim/routes.toml" --route "$r" \
      --store "$OUT/live.sqlite" "$OUT/sim/telemetry.parquet" >/dev/null
  done
fi

"$BIN/busenergy" serve --routes "$OUT/sim/routes.toml" --store "$OUT/live.sqlite" \
  --listen "$LISTEN" &
SERVE=$!
PUB=
stop() {
  [ -n "$PUB" ] && kill "$PUB" 2>/dev/null || true
  kill -TERM "$SERVE" 2>/dev/null || true
  wait "$SERVE" 2>/dev/null || true
}
trap stop EXIT INT TERM
for _ in $(seq 1 60); do
  "$BIN/python" -c 'import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=1)' \
    "http://$LISTEN/healthz" >/dev/null 2>&1 && break
  sleep 0.5
done
echo
echo "busenergy is live:   http://$LISTEN/"
echo "  vehicles:          http://$LISTEN/api/vehicles"
echo "  event stream:      http://$LISTEN/api/stream"
echo "  metrics:           http://$LISTEN/metrics"
echo "publishing $BUSES buses at ${SPEED}x real time; Ctrl-C stops"
echo
"$BIN/busenergy" publish --to "http://$LISTEN" --speed "$SPEED" "$OUT/sim/telemetry.csv" &
PUB=$!
wait "$PUB" || true
PUB=
echo "the fleet's day is published; the service keeps running (Ctrl-C stops it)"
wait "$SERVE"
