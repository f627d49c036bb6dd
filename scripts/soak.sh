#!/usr/bin/env bash
# Real-time soak (issue 13): the whole pipeline with the recorder, in real
# time at 1 kHz (launch/soak.toml), for DURATION seconds of flight; samples
# every process's resident memory and CPU time from /proc every INTERVAL s,
# then prints per process: RSS at the start of the flight, at its end and
# the largest, and the CPU share of one core in the first and the last
# fifth of the flight. A measurement, not a test: it asserts nothing.
#
#   scripts/soak.sh [DURATION_S (1800)] [OUT (out/soak)] [INTERVAL_S (10)]
#
# Writes OUT/soak.csv (t_s, process, rss_kib, cpu_s) and OUT/soak.md, and the
# run's own outputs in OUT/run.
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-1800}
out=${2:-out/soak}
interval=${3:-10}
mkdir -p "$out"
out=$(cd "$out" && pwd)
cargo build --release --quiet -p quad-ilc -p plant-sim -p mocap-feed \
    -p observer -p controller -p learner -p quad-ilc-recorder
prefix="soak-$$"
config="$out/soak.toml"
sed "s/^max_duration_s = .*/max_duration_s = $duration.0/" launch/soak.toml >"$config"

# The launcher in its own process group, so everything it started can be
# taken down at once, whatever happens to this script.
setsid target/release/quad-ilc launch --config "$config" --out "$out/run" \
    --prefix "$prefix" >"$out/launch.log" 2>&1 &
launcher=$!
cleanup() { kill -TERM -- "-$launcher" 2>/dev/null || true; }
trap cleanup EXIT INT TERM

clk=$(getconf CLK_TCK)
echo "t_s,process,rss_kib,cpu_s" >"$out/soak.csv"
start=$(date +%s)
echo "soak: $duration s of flight at 1 kHz in real time, sampled every $interval s; output in $out"
while kill -0 "$launcher" 2>/dev/null; do
    now=$(($(date +%s) - start))
    for pid in $(pgrep -f -- "--prefix $prefix" || true); do
        [ -r "/proc/$pid/stat" ] || continue
        name=$(tr '\0' ' ' <"/proc/$pid/cmdline" | awk '{n=$1; sub(".*/", "", n); print n}')
        rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo 0)
        # utime and stime: fields 14 and 15, after the command in parentheses.
        cpu=$(sed 's/.*) //' "/proc/$pid/stat" | awk -v clk="$clk" '{printf "%.2f", ($12 + $13) / clk}')
        echo "$now,$name,${rss:-0},$cpu" >>"$out/soak.csv"
    done
    sleep "$interval"
done
trap - EXIT
wait "$launcher" && status=0 || status=$?
# The soak ends by launch.max_duration_s, which the launcher reports as an error.
if grep -q "exceeded launch.max_duration_s" "$out/launch.log"; then
    status=0
fi
echo "launcher exited (soak status $status; log: $out/launch.log)"

python3 - "$out/soak.csv" "$out/soak.md" <<'EOF'
import csv, sys
from collections import defaultdict
rows = defaultdict(list)
for r in csv.DictReader(open(sys.argv[1])):
    rows[r["process"]].append((int(r["t_s"]), int(r["rss_kib"]), float(r["cpu_s"])))
lines = ["| process | RSS first (MiB) | RSS last (MiB) | RSS max (MiB) | CPU first fifth (% of a core) | CPU last fifth (% of a core) | samples |",
         "|---|---|---|---|---|---|---|"]
def share(points):
    if len(points) < 2 or points[-1][0] == points[0][0]:
        return float("nan")
    return 100.0 * (points[-1][2] - points[0][2]) / (points[-1][0] - points[0][0])
for name, p in sorted(rows.items()):
    p.sort()
    # Skip the first minute (start-up, take-off) for the memory baseline.
    steady = [x for x in p if x[0] >= p[0][0] + 60] or p
    n = len(steady)
    first, last = steady[: max(2, n // 5)], steady[-max(2, n // 5):]
    lines.append(f"| {name} | {steady[0][1]/1024:.1f} | {steady[-1][1]/1024:.1f} | {max(x[1] for x in steady)/1024:.1f} | {share(first):.1f} | {share(last):.1f} | {len(p)} |")
text = "\n".join(lines) + "\n"
open(sys.argv[2], "w").write(text)
print(text)
EOF
exit "$status"
