#!/usr/bin/env bash
# benchmarks/equivalence.sh TREE OUT: what a behaviour-preserving change must leave identical, on the
# tiny preset with fixed seeds, for the code in TREE (a checkout or a `git worktree` of another
# revision): two 20-batch trainings (mdpc, csgn_split; csv losses every step and checkpoints), their
# sgm-eval (results.json with bootstrap replicates) and a 2-trial tiny sweep report. Compare two
# outputs with benchmarks/equivalence_compare.py A B. Data and the ERD bundle are built once in
# $EQV (default /tmp/sgm_eqv) with TREE's code and shared. About 5 min on 2 cores.
#   git worktree add /tmp/before 3c2f5b6
#   benchmarks/equivalence.sh /tmp/before /tmp/eq_before && benchmarks/equivalence.sh . /tmp/eq_after
#   .venv/bin/python benchmarks/equivalence_compare.py /tmp/eq_before /tmp/eq_after
set -euo pipefail
TREE=$(cd "$1" && pwd); OUT=$2
PY=${PY:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}
EQV=${EQV:-/tmp/sgm_eqv}
export PYTHONPATH=$TREE OMP_NUM_THREADS=1 WANDB_MODE=offline WANDB_SILENT=true WANDB_DISABLE_GIT=true MPLBACKEND=Agg
D=$EQV/tiny; ERD=$EQV/erd.pt
SMALL="model.feat_dim=32 model.latent_channels=8 model.hidden=32 model.joint_hidden=40 model.critic_hidden=16
  model.scene_encoder.decoder_width=8 data.crop_size=32 data.batch_size=4 trainer.enable_progress_bar=false
  trainer.precision=32-true"
mkdir -p "$OUT" "$EQV"; OUT=$(cd "$OUT" && pwd); cd "$OUT"
test -f $D/index.json || $PY -m sgm data source=synth preset=tiny out=$D seed=0 progress=false
test -f $ERD || $PY -m sgm eval task=train_erd data.root=$D erd.path=$ERD 'erd.lengths=[16,32]' erd.epochs=1 progress=false
for ab in mdpc csgn_split; do
  # shellcheck disable=SC2086
  $PY -m sgm train data.root=$D ablation=$ab $SMALL logger=csv max_batches=20 trainer.val_check_interval=10 \
    trainer.limit_val_batches=2 quick_eval.windows=8 quick_eval.reference_windows=32 quick_eval.bundle_path=$ERD \
    run_dir=$OUT/run_$ab sample_sheet=false checkpoint_every=null trainer.log_every_n_steps=1
  $PY -m sgm eval ckpt=$OUT/run_$ab/checkpoints/final.ckpt data.root=$D erd.path=$ERD 'erd.lengths=[16,32]' \
    max_windows=24 num_samples=2 reference_windows=64 bootstrap.replicates=20 progress=false out=$OUT/eval_$ab \
    cache_reference=false
done
cat > tiny_sweep.yaml <<EOS
name: tiny
base: [data.root=$D, model.feat_dim=32, model.latent_channels=8, model.hidden=32, model.joint_hidden=40,
       model.critic_hidden=16, model.scene_encoder.decoder_width=8, data.crop_size=32, data.batch_size=4,
       trainer.enable_progress_bar=false, trainer.precision=32-true, logger=wandb, max_batches=3,
       trainer.val_check_interval=2, trainer.limit_val_batches=1, sample_sheet=false,
       quick_eval.bundle_path=$ERD, quick_eval.windows=8, quick_eval.reference_windows=32]
grid: {ablation: [m, mdpc], seed: [0]}
objective: {metric: test/fid_ave, direction: minimize}
eval: {splits: [test], max_windows: 6, num_samples: 2, reference_windows: 48, erd.path: $ERD,
       'erd.lengths': [16, 32], bootstrap.replicates: 20, bootstrap.folds: 3}
dir: $OUT/sweep
EOS
$PY -m sgm sweep tiny_sweep.yaml
