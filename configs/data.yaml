# sgm-data: build or convert a processed dataset (see docs/data_format.md).
#   sgm-data source=synth preset=default out=data/synth_default seed=0
#   sgm-data source=gta_im raw=/path/to/GTA-IM out=data/gta_im
#   sgm-data source=prox raw=/path/to/PROX out=data/prox prox.smplx_dir=/path/to/models
source: synth          # synth | gta_im | prox
out: data/${source}_${preset}
overwrite: false       # true: replace a processed root (only what sgm-data wrote; other files are kept)
keep_erd: true         # with overwrite: keep <out>/erd/ (the trained ERD bundle); false replaces it too
progress: true
summary: true          # write summary.json and contact_sheet.png into out

# synthetic benchmark
preset: default        # tiny | default | large | prox_like (PROX-like fine-tuning target)
seed: 0
workers: null          # processes; null = all cores

# GTA-IM
raw: null              # folder holding GTA-IM sequence folders (or one sequence folder)
gta_im:
  height: 180          # stored image height (width keeps the aspect ratio)
  window_step: 5       # condition images are stored every window_step frames
  fps: 30.0            # only the 30 fps release converts (the paper's windows are defined at 30 fps)
  min_frames: 65
  default_split: train
  splits: {}           # e.g. {test: [room ids or sequence names], test_view: [...]}
  split_file: null     # or a split file, e.g. splits/gta_im_paper.yaml (the paper's protocol)
  scenes: null         # YAML/JSON sequence -> scene id, for sequences whose realtimeinfo.gz has no room

# PROX (raw = the PROX root holding calibration/ cam2world/ recordings/ fittings/)
prox:
  smplx_dir: null      # folder with SMPLX_MALE.npz, SMPLX_FEMALE.npz (or their smplx/ subfolder)
  joints_dir: null     # or precomputed joints: <joints_dir>/<recording>.npz (frames, joints)
  height: 180          # stored image height (1920x1080 -> 320x180)
  window_step: 5
  min_frames: 65
  default_split: train
  splits: {}           # {test: [scene or recording names], ...}
  split_file: null     # or e.g. splits/prox_paper.yaml (10 train / 2 test scenes)
  recordings: null     # a list of recording names to convert (null = all)

defaults:
  - hydra: default
  - _self_
  - override hydra/job_logging: stdout
