#!/usr/bin/env bash
# Training throughput of this checkout against an older revision, in one run on one machine:
#   benchmarks/throughput_vs_revision.sh [REV=2cf8f44] [ROUNDS=2] [BATCHES=10]
# Checks REV out into a temporary git worktree, then alternates the two revisions' own
# benchmarks/train_throughput.py (each with its own configs' experiment=cpu_budget defaults) so a
# noisy neighbour hits both alike; prints each JSON line and the ratio of the medians. Needs a
# quiet machine: nothing else may share the cores while it runs. OLD_ARGS: extra Hydra overrides for
# the old revision only, e.g. OLD_ARGS=model.scene_encoder.trunk_bf16=false to run an old
# revision's trunk in float32 as today's `auto` does on a CPU without native bf16.
set -euo pipefail
cd "$(dirname "$0")/.."
REV=${1:-2cf8f44}; ROUNDS=${2:-2}; BATCHES=${3:-10}
ROOT=${DATA:-data/synth_default}
WT=$(mktemp -d /tmp/sgm_rev_XXXX)
trap 'git worktree remove --force "$WT" >/dev/null 2>&1 || rm -rf "$WT"' EXIT
git worktree add --detach "$WT" "$REV" >/dev/null 2>&1
run() {  # $1 = source tree, then extra overrides
  local tree=$1; shift
  PYTHONPATH="$tree" .venv/bin/python "$tree/benchmarks/train_throughput.py" --root "$PWD/$ROOT" --batches "$BATCHES" \
    --rounds 1 experiment=cpu_budget "$@" 2>/dev/null | python3 -c 'import json,sys; d=json.load(sys.stdin); print(json.dumps({k: d[k] for k in ("revision","machine","batch_size","n_critic","bare_windows_per_s","lightning_windows_per_s")}))'
}
old=(); new=()
for _ in $(seq "$ROUNDS"); do
  o=$(run "$WT" ${OLD_ARGS:-}); echo "old $o"; old+=("$(echo "$o" | python3 -c 'import json,sys; print(json.load(sys.stdin)["lightning_windows_per_s"])')")
  n=$(run "$PWD"); echo "new $n"; new+=("$(echo "$n" | python3 -c 'import json,sys; print(json.load(sys.stdin)["lightning_windows_per_s"])')")
done
python3 - "${old[*]}" "${new[*]}" <<'PY'
import statistics, sys
o = [float(x) for x in sys.argv[1].split()]; n = [float(x) for x in sys.argv[2].split()]
print(f"lightning windows/s median: old {statistics.median(o):.2f}, new {statistics.median(n):.2f}, "
      f"ratio {statistics.median(n) / statistics.median(o):.2f}x")
PY
