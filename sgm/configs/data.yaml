# sgm-data: build or convert a processed dataset (see docs/data_format.md).
#   sgm-data source=synth preset=default out=data/synth_default seed=0
#   sgm-data source=gta_im raw=/path/to/GTA-IM out=data/gta_im
source: synth          # synth | gta_im
out: data/${source}_${preset}
overwrite: false
progress: true
summary: true          # write summary.json and contact_sheet.png into out

# synthetic benchmark
preset: default        # tiny | default | large
seed: 0
workers: null          # processes; null = all cores

# GTA-IM
raw: null              # folder holding GTA-IM sequence folders (or one sequence folder)
gta_im:
  height: 180          # stored image height (width keeps the aspect ratio)
  window_step: 5       # condition images are stored every window_step frames
  fps: 30.0
  min_frames: 65
  default_split: train
  splits: {}           # e.g. {test: [room ids or sequence names], test_view: [...]}

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false

defaults:
  - _self_
  - override hydra/job_logging: stdout
