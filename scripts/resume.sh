#!/usr/bin/env bash
# Resuming the identification state (issue 15): the ramp launch/identified/ramp.toml
# started from the corrections file of launch/identified/fixed.toml (22 iterations
# at λ = 0.7) with its fit and estimates, with its fit only (the file's [[estimate]]
# tables removed), and from no file, on several seeds of the vehicle's noise.
# Prints a Markdown table of the largest norm of the first iteration after each
# change of λ and of the last iteration; every cell is measured by this run.
#
#   scripts/resume.sh            # seeds 1–6 (about four minutes in release; the README's table)
#   scripts/resume.sh 1 2        # a subset, or other seeds
#
# Runs `quad-ilc simulate` (in one process) into a temporary folder.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p quad-ilc
bin="$PWD/target/release/quad-ilc"
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(1 2 3 4 5 6)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for s in "${seeds[@]}"; do
  for case in fixed ramp; do
    sed "s/^seed = 1$/seed = $s/" "launch/identified/$case.toml" > "$work/$case$s.toml"
    grep -q "^seed = $s$" "$work/$case$s.toml"
  done
  sim() { "$bin" simulate --force --config "$@" > /dev/null 2>&1; }
  sim "$work/fixed$s.toml" --out "$work/learnt$s"
  # The same file without its estimates: everything before the first [[estimate]].
  python3 - "$work/learnt$s/corrections.toml" "$work/fit$s.toml" <<'PY'
import sys
text = open(sys.argv[1]).read()
cut = text.find("[[estimate]]")
assert cut > 0, "the identified run saved no estimates"
open(sys.argv[2], "w").write(text[:cut])
PY
  sim "$work/ramp$s.toml" --out "$work/full$s" --corrections "$work/learnt$s/corrections.toml"
  sim "$work/ramp$s.toml" --out "$work/fitonly$s" --corrections "$work/fit$s.toml"
  sim "$work/ramp$s.toml" --out "$work/zero$s" --no-record
done

python3 - "$work" "${seeds[@]}" <<'PY'
import json, sys
work, seeds = sys.argv[1], sys.argv[2:]
cm = lambda v: f"{100 * v:.1f}"
print("| started from | seed | first iteration after each change of λ, cm | last iteration, cm |")
print("|---|---|---|---|")
for kind, name in [("full", "the file, its fit and estimates"),
                   ("fitonly", "the file's fit only"),
                   ("zero", "no file")]:
    for s in seeds:
        its = json.load(open(f"{work}/{kind}{s}/summary.json"))["iterations"]
        norms = [max(i["coefficient_norms_m"]) for i in its]
        lams = [i["lambda"] for i in its]
        jumps = [norms[i] for i in range(1, len(its)) if lams[i] != lams[i - 1]]
        print(f"| {name} | {s} | {', '.join(cm(j) for j in jumps)} | {cm(norms[-1])} |")
PY
