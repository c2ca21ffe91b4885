#!/usr/bin/env bash
# One recipe probe (docs/results/probes.md): the main job's setup for a fixed wall time on ONE
# thread, so that two probes can run side by side on a 2-core machine, one per core.
#   benchmarks/probe.sh <name> [minutes] [hydra overrides ...]
# Writes runs/probes/<name>/ (result.json with val_history; probe.json with the command).
set -euo pipefail
cd "$(dirname "$0")/.."
name=$1; minutes=$2; shift 2
out=runs/probes/$name
rm -rf "$out"; mkdir -p "$out"
printf '{"name": "%s", "minutes": %s, "revision": "%s", "overrides": "%s", "started": "%s"}\n' \
  "$name" "$minutes" "$(git rev-parse --short HEAD)$(git diff --quiet || echo +dirty)" "$*" "$(date -Is)" > "$out/probe.json"
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/sgm-train data.root=${DATA:-data/synth_default} experiment=cpu_budget \
  run_dir="$out" logger=none trainer.enable_progress_bar=false trainer.max_time="00:00:$(printf %02d "$minutes"):00" \
  checkpoint_every=null "$@" > "$out/train.log" 2>&1
