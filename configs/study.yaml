# sgm-study build: the paper's user study (Table 5): the same test conditions for every
# checkpoint plus the ground truth, one blinded clip per (method, condition).
#   sgm-study build ckpts=[runs/csgn/checkpoints/final.ckpt,runs/mdpc/checkpoints/final.ckpt] \
#     names=[CSGN,CSGN+M+G] data.root=data/synth_default n=20 out=studies/table5
ckpts: []                # checkpoints to compare
names: []                # one label per checkpoint (the report's rows; never shown to raters)
gt: true                 # add the real motions of the same windows as the "GT" row
out: null                # the study folder to write (required)
overwrite: false
data:
  root: data/synth_default
  split: test
  window_step: 5
  crop_px: null
n: 10                    # conditions (test windows); every method gets the same n: equal counts
seed: 0                  # picks the windows and the models' latent draws
render_size: 128         # px of the scene crop the clips are drawn on
clip:
  scale: 2               # the crop is enlarged this many times in the clip
  frame_step: 2          # draw every frame_step-th frame; clips play in real time
progress: true
title: "Scene-aware human motion: a user study"
instructions: >-
  Each clip shows a person's motion (skeleton and the path walked so far) drawn over the scene
  it happens in. Score how compatible the motion is with the scene, and how compatible the
  trajectory and the poses are with each other, from 1 (strongly abnormal) to 5 (strongly compatible).
scores:                  # the two scores of the paper's Table 5 (key: question)
  scene: "Scene compatibility: does the motion fit the scene (on the floor, not through furniture or walls)?"
  motion: "Motion compatibility: do the trajectory and the poses fit each other (natural steps, no sliding or jitter)?"
scale_labels: ["1 strongly abnormal", "2 abnormal", "3 neutral", "4 compatible", "5 strongly compatible"]
