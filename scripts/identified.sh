#!/usr/bin/env bash
# The identified learner against the paper's (issue 15): every case of
# launch/identified/*.toml (learning.model = "identified", `paper` vehicle,
# guard off), the same without the identified learner's trust region, and the
# same flight with the nominal model (learning.model =
# "nominal", the configs of launch/section-vi/), on several seeds of the
# vehicle's noise. Prints a Markdown table; every cell is measured by this run.
#
#   scripts/identified.sh            # seeds 1–6 (about half a minute in release; the README's table)
#   scripts/identified.sh 1 2 3      # a subset, or other seeds
#
# Builds and runs only the core crate's example (see its doc for the criteria).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p quad-ilc-core --example section_vi
ex=target/release/examples/section_vi
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(1 2 3 4 5 6)

cell() { "$ex" --cell "$@" | cut -f3; }
# The largest norm (cm) of the first iteration at each new λ of a ramp.
jumps() {
  "$ex" --verbose "$@" | awk '$2 == "λ" && $1 ~ /^[0-9]+$/ {
      if (seen && $3 != last) printf "%s%s", (n++ ? ", " : ""), $7
      seen = 1; last = $3
    } END { print "" }'
}

echo "| case | seed | nominal G (18), γ by (30) | identified Ĝ, γ per harmonic | the same without its trust region |"
echo "|---|---|---|---|---|"
for case in fixed lambda09 direct ramp; do
  for seed in "${seeds[@]}"; do
    s=(--set "plant.seed=$seed")
    nominal=$(cell "launch/identified/$case.toml" "${s[@]}" --set 'learning.model="nominal"' --set 'learning.step_size="paper"')
    identified=$(cell "launch/identified/$case.toml" "${s[@]}")
    unchecked=$(cell "launch/identified/$case.toml" "${s[@]}" --set 'learning.identification.trust_region=false')
    echo "| $case | $seed | $nominal | $identified | $unchecked |"
  done
done
echo
echo "Ramp: largest ‖E(kΩ0)‖ (cm) of the first iteration after each change of λ (0.75 … 1.0)"
echo
echo "| seed | nominal G (18), γ by (30) | identified Ĝ | the same without its trust region |"
echo "|---|---|---|---|"
for seed in "${seeds[@]}"; do
  s=(--set "plant.seed=$seed")
  nominal=$(jumps launch/identified/ramp.toml "${s[@]}" --set 'learning.model="nominal"' --set 'learning.step_size="paper"')
  identified=$(jumps launch/identified/ramp.toml "${s[@]}")
  unchecked=$(jumps launch/identified/ramp.toml "${s[@]}" --set 'learning.identification.trust_region=false')
  echo "| $seed | $nominal | $identified | $unchecked |"
done
