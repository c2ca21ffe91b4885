# sgm-fig7 (python -m sgm.cli.fig7): the paper's Fig. 7, trajectory std over time of K samples, one
# curve per checkpoint. Windows and sample seeds are sgm-eval's (same seed / max_windows / batch_size).
#   python -m sgm.cli.fig7 ckpts=[a.ckpt,b.ckpt] names=[SGM,Deterministic] data.root=data/synth_default
ckpts: []
names: null              # legend labels, one per checkpoint (default: each checkpoint's row name)
out: docs/results/synth_fig7.png   # the plot; <out>.json beside it holds the curves
data:
  root: data/synth_default
  window_step: 5
  crop_px: null
split: test
num_samples: 5           # K (the paper's 5)
max_windows: 200
batch_size: 32
seed: 0
progress: true

defaults:
  - hydra: default
  - _self_
  - override hydra/job_logging: stdout
