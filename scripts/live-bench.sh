#!/usr/bin/env bash
# What the live view costs a lockstep run (issue 18): the README's main job
# (`quad-ilc launch --config launch/ramp.toml`, lockstep, as fast as the
# machine allows) without the live view, with it and no client, and with it
# and a client that subscribes to every channel and then reads nothing (a
# stalled viewer; tests/peers/foxglove_client.py --read-nothing). Runs each
# alternately, ROUNDS times (default 3), and prints the wall times and the
# median overhead as a Markdown table; every number is measured by this run.
#
#   scripts/live-bench.sh        # 3 rounds, about 2 minutes
#   scripts/live-bench.sh 5      # 5 rounds
#
# Needs the release build and the Python peers (scripts/test installs them
# into target/test-python).
set -euo pipefail
cd "$(dirname "$0")/.."
rounds="${1:-3}"
cargo build --release -q --workspace
bin=target/release/quad-ilc
py=python3
[ -x target/test-python/bin/python3 ] && py=target/test-python/bin/python3
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
port() { "$py" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

# One run; prints its wall time in seconds.
run() {
  local mode="$1" out="$work/run" p client=""
  rm -rf "$out"
  local args=(launch --config launch/ramp.toml --out "$out")
  if [ "$mode" != off ]; then
    p="$(port)"
    args+=(--live "127.0.0.1:$p")
  fi
  local t0 t1
  t0=$(date +%s.%N)
  if [ "$mode" = stalled ]; then
    "$py" tests/peers/foxglove_client.py "ws://127.0.0.1:$p" --read-nothing --seconds 600 \
      >/dev/null 2>&1 &
    client=$!
  fi
  "$bin" "${args[@]}" >"$work/log" 2>&1 || { cat "$work/log" >&2; exit 1; }
  t1=$(date +%s.%N)
  [ -n "$client" ] && { kill "$client" 2>/dev/null || true; wait "$client" 2>/dev/null || true; }
  awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.3f", b - a }' 
}

declare -A times
for _ in $(seq "$rounds"); do
  for mode in off idle stalled; do
    times[$mode]+="$(run "$mode") "
  done
done
median() { tr ' ' '\n' | grep -v '^$' | sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
base=$(echo "${times[off]}" | median)
echo "| launch/ramp.toml, lockstep | wall times (s) | median (s) | overhead |"
echo "|---|---|---|---|"
for mode in off idle stalled; do
  m=$(echo "${times[$mode]}" | median)
  label=$([ "$mode" = off ] && echo "no live view" || ([ "$mode" = idle ] && echo "--live, no client" || echo "--live, a client that reads nothing"))
  over=$(awk -v m="$m" -v b="$base" 'BEGIN { print 100 * (m - b) / b }')
  printf "| %s | %s| %.2f | %+.1f %% |\n" "$label" "$(for t in ${times[$mode]}; do printf '%.2f ' "$t"; done)" "$m" "$over"
done
