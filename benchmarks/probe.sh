#!/usr/bin/env bash
# One recipe probe (docs/results/probes.md): the main job's setup for a fixed number of batches
# on ONE thread, so that two probes can run side by side on a 2-core machine (one per core) and
# a busy neighbour changes only their wall time, not what they learn.
#   benchmarks/probe.sh <name> <batches> [hydra overrides ...]
# Writes runs/probes/<name>/ (result.json with val_history; probe.json with the command).
set -euo pipefail
cd "$(dirname "$0")/.."
name=$1; batches=$2; shift 2
out=runs/probes/$name
rm -rf "$out"; mkdir -p "$out"
printf '{"name": "%s", "batches": %s, "revision": "%s", "overrides": "%s", "started": "%s"}\n' \
  "$name" "$batches" "$(git rev-parse --short HEAD)$(git diff --quiet || echo +dirty)" "$*" "$(date -Is)" > "$out/probe.json"
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/sgm-train data.root=${DATA:-data/synth_default} experiment=cpu_budget \
  run_dir="$out" logger=none trainer.enable_progress_bar=false trainer.max_time=null max_batches="$batches" \
  checkpoint_every=null "$@" > "$out/train.log" 2>&1
