#!/usr/bin/env bash
# The identified learner against the paper's (issue 15): every case of
# launch/identified/*.toml (learning.model = "identified", `paper` vehicle,
# guard off) and the same flight with the nominal model (learning.model =
# "nominal", the configs of launch/section-vi/), on several seeds of the
# vehicle's noise. Prints a Markdown table; every cell is measured by this run.
#
#   scripts/identified.sh            # seeds 1 2 3 (about half a minute in release)
#   scripts/identified.sh 1 2 3 4 5  # other seeds
#
# Builds and runs only the core crate's example (see its doc for the criteria).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p quad-ilc-core --example section_vi
ex=target/release/examples/section_vi
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(1 2 3)

cell() { "$ex" --cell "$@" | cut -f3; }

echo "| case | seed | nominal G (18), γ by (30) | identified Ĝ, γ per harmonic |"
echo "|---|---|---|---|"
for case in fixed lambda09 direct ramp; do
  for seed in "${seeds[@]}"; do
    s=(--set "plant.seed=$seed")
    nominal=$(cell "launch/identified/$case.toml" "${s[@]}" --set 'learning.model="nominal"' --set 'learning.step_size="paper"')
    identified=$(cell "launch/identified/$case.toml" "${s[@]}")
    echo "| $case | $seed | $nominal | $identified |"
  done
done
