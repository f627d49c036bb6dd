#!/usr/bin/env bash
# Does any vehicle near the `paper` profile give the paper's three outcomes?
# Runs the eight cases of scripts/section-vi.sh (fixed λ = 0.7; λ = 0.9 and
# λ = 1.0 from zero with γ by (30), 0.5 and 0.25; the ramp), guard off, on
# every combination of the four estimates of docs/vehicle-model.md that the
# outcomes are most sensitive to, each at a lower and at its `paper` value:
#
#   latency compensation  off (the `paper` controller) | 20 ms (a lab that
#                         predicts over its command latency)
#   command latency       10 ms | 20 ms (`paper`)
#   lags                  thrust 20 ms, rate 10 ms | 30 ms, 20 ms (`paper`)
#   thrust limit          18.5 m/s² (`paper`, +4.8 %) | 19.4 m/s² (+10 %); the
#                         law's clamp follows it, as in launch/section-vi/
#
# Prints one Markdown row per vehicle (conv = converges, fail = fails, neither,
# by the criteria of the section_vi example) and how many of the eight cases
# match the paper. A measurement of the model, not a search for a vehicle:
# nothing here is picked from the table.
#
#   scripts/section-vi-grid.sh            # 16 vehicles, seed 1 (about a minute in release)
#   scripts/section-vi-grid.sh --seed 2
set -euo pipefail
cd "$(dirname "$0")/.."
seed=1
if [ "${1:-}" = --seed ]; then
  seed=${2:?--seed needs a number}
fi
cargo build --release -q -p quad-ilc-core --example section_vi
ex=target/release/examples/section_vi

# Case: config, step size, the paper's outcome.
cases=(
  "fixed|\"paper\"|converges"
  "lambda09|\"paper\"|fails"
  "lambda09|0.5|fails"
  "lambda09|0.25|fails"
  "direct|\"paper\"|fails"
  "direct|0.5|fails"
  "direct|0.25|fails"
  "ramp|\"paper\"|converges"
)

ms() { awk -v x="$1" 'BEGIN { printf "%.0f", x * 1000 }'; }

row() {
  local label=$1
  shift
  local cells="" matched=0
  for c in "${cases[@]}"; do
    IFS='|' read -r file gamma paper <<<"$c"
    local got
    got=$("$ex" launch/section-vi/$file.toml --cell --set "learning.step_size=$gamma" \
      --set "plant.seed=$seed" "$@" | cut -f3 | cut -d: -f1)
    [ "$got" = "$paper" ] && matched=$((matched + 1))
    case $got in
      converges) got=conv ;;
      fails) got=fail ;;
    esac
    cells="$cells $got |"
  done
  echo "| $label |$cells $matched / 8 |"
}

echo "| vehicle (seed $seed) | fixed (30) | λ 0.9 (30) | λ 0.9 0.5 | λ 0.9 0.25 | λ 1 (30) | λ 1 0.5 | λ 1 0.25 | ramp (30) | as the paper |"
echo "|---|---|---|---|---|---|---|---|---|---|"
echo "| paper | conv | fail | fail | fail | fail | fail | fail | conv | 8 / 8 |"
for comp in 0.0 0.02; do
  for lat in 0.01 0.02; do
    for lags in "0.02 0.01" "0.03 0.02"; do
      read -r tl rl <<<"$lags"
      for thrust in 18.5 19.4; do
        label="comp $(ms "$comp") ms, latency $(ms "$lat") ms, lags $(ms "$tl")/$(ms "$rl") ms, thrust $thrust"
        row "$label" \
          --set "controller.latency_compensation_s=$comp" \
          --set "plant.command_latency_s=$lat" \
          --set "plant.thrust_lag_s=$tl" --set "plant.rate_lag_s=$rl" \
          --set "plant.thrust_max_mps2=$thrust" --set "controller.thrust_max_mps2=$thrust"
      done
    done
  done
done
