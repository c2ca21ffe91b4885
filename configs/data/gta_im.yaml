defaults:
  - synth
  - _self_
root: data/gta_im
crop_size: 128
