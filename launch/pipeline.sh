#!/usr/bin/env bash
# Starts the five quad-ilc processes by hand, without the `quad-ilc launch`
# supervisor: for people who run the pipeline from their own tooling (systemd,
# tmux, a robot's launch system). `quad-ilc launch` does the same and also
# writes summary.json and the figures; this script only starts, logs and stops.
#
#   launch/pipeline.sh CONFIG [PREFIX] [LOGDIR]
#
# Environment: QUAD_ILC_BIN_DIR (default target/release), VEHICLE (default
# plant-sim, or mavlink-bridge), MOCAP_SOURCE (default sim), CLOCK (lockstep or
# real-time; default: the config's launch.clock), RUST_LOG.
set -euo pipefail
config=${1:?usage: launch/pipeline.sh CONFIG [PREFIX] [LOGDIR]}
prefix=${2:-quad-ilc-$$}
logdir=${3:-out/pipeline-$prefix/logs}
bin=${QUAD_ILC_BIN_DIR:-$(cd "$(dirname "$0")/.." && pwd)/target/release}
vehicle=${VEHICLE:-plant-sim}
source=${MOCAP_SOURCE:-sim}
mkdir -p "$logdir"
common=(--config "$config" --prefix "$prefix")
[ -n "${CLOCK:-}" ] && common+=(--clock "$CLOCK")

pids=()
stop() {
  trap - INT TERM EXIT
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap stop INT TERM EXIT

# Consumers first; each process waits for its subscribers before publishing.
"$bin/learner" "${common[@]}" >>"$logdir/learner.log" 2>&1 & pids+=($!)
"$bin/controller" "${common[@]}" >>"$logdir/controller.log" 2>&1 & pids+=($!)
"$bin/observer" "${common[@]}" >>"$logdir/observer.log" 2>&1 & pids+=($!)
"$bin/mocap-feed" "${common[@]}" --source "$source" >>"$logdir/mocap-feed.log" 2>&1 & pids+=($!)
"$bin/$vehicle" "${common[@]}" >>"$logdir/$vehicle.log" 2>&1 & pids+=($!)
echo "started ${#pids[@]} processes with prefix $prefix; logs in $logdir; Ctrl-C stops them" >&2

# The first process to exit ends the run.
set +e
wait -n "${pids[@]}"
status=$?
echo "a process exited with status $status; stopping the others" >&2
exit "$status"
