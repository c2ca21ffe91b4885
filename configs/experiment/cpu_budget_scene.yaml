# @package _global_
# The main job's recipe with the scene terms of the scene probes' best trade so far (beyond the
# paper; docs/results/scene_probes.md, round 8, V_path100_pace: on the `views` benchmark at 800
# batches, two seeds, the same paths turned enter boxes 2.11x / 1.85x as often as its own, exact
# collision 0.14 / 0.16, Motion FID 13.2 / 16.9 against GT's 2.2; the hinge on every joint:
# 17-20). The paper's rows keep every scene term off; this is the recipe to start from when the
# paths should use the scene (it misses the FID target, so it is not the default). Chosen on val:
# FID 13.4 (fid_parts, 300 windows) against 19-25 for weight 300 and the all-joint rows, and
# quick-val exact collision 0.17 against 0.34 with the reach term; the test numbers above report it:
#   sgm-train experiment=cpu_budget_scene data.root=data/synth_views max_batches=800 trainer.max_time=00:01:45:00
# Round 10: trained on to 1,600 batches its FID falls to 6.6 / 9.9 but its paths collide as a
# straight walk does (exact 0.21 / 0.28): the scene use is an 800-batch one. Round 11: three times
# the hinge from batch 800 keeps it (the schedule below; chosen on val, both seeds: quick-val exact
# collision 0.08 / 0.17 at 1,600 against 0.20 / 0.38 without it, fid_parts FID 9.2 / 11.8 against
# 7.1 / 10.9); on test: exact 0.11 / 0.20, the other view's image 2.25x / 1.46x, FID 9.0 / 11.0.
# Rounds 12-13: a factor that keeps growing, 1 at batch 800 to 10 at 1,200 (the schedule below),
# collides less at both seeds and in all three of its draws (quick-val exact collision at 1,600:
# 0.05 / 0.06 at seed 0, 0.09 at seed 1, against x3's 0.08 / 0.17), at a fid_parts val FID of
# 8.4 / 11.4 / 15.8 against 9.2 / 11.8: a cost within what two draws of one seed spread (8.4 vs 11.4).
# Round 14: the ramp's paths barely fan out (trajectory std at the last frame 0.12-0.14 m, target
# 0.3); the mode-seeking term moved from the whole motion to the path alone from batch 800, ramped
# beside the hinge (the schedules below), spreads them to 0.40-0.43 m and lowers Motion FID (fid_parts
# val 6.7 / 9.4 against 11.4 / 15.8, both seeds), at quick-val exact collision 0.07 / 0.13 against
# 0.055 / 0.086 (on test 0.12 / 0.17 against 0.07 / 0.14); on the whole motion at x10 it doubled FID.
# Round 16: the hinge of the first 8 generated frames moves the body too from batch 800 (a third to
# a half of the val collisions were knees and ankles beside a box by frame 8): by frame 8 0.008 /
# 0.008 of the val samples collide against 0.021 / 0.031, fid_parts val FID 6.8 / 7.8 against
# 6.7 / 9.4; on test exact collision 0.084 / 0.109 against 0.120 / 0.173, FID 6.1 / 7.4.
# Round 17: the EMA copy at decay 0.995 (below): under the warm-up rule its decay follows
# (1 + n) / (10 + n), 0.989 at batch 800 to 0.994 at 1,600, instead of a flat 0.99 after batch 890;
# the live weights are the same (the copy never feeds back); fid_parts val FID 6.4 / 7.6 against
# 6.8 / 7.8, on test FID 5.8 / 7.0 against 6.1 / 7.4 at the same collisions (another view's image
# 2.95x / 1.96x, was 3.16x / 2.13x). A flat 0.998 (warmup 1) lowered FID more but collided twice as
# often on val: it still averages the weights from before batch 800.
# Rounds 18-19: trained on past batch 1,600 the paths collide less (test exact 0.082 / 0.083 at
# 2,400) but Motion FID rises at both seeds, and no lever a resume can switch (the path term, the
# body frames or the hinge decayed, both learning rates decayed to 0, faster critics, the hinge off
# the encoder) holds it: the recipe stops at 1,600, its lowest val FID.
# Round 20: two critic steps per batch from batch 800 (n_critic 2) raise the body's val FID at one seed
# and lower it by 0.2 at the other (fid_parts 7.9 / 7.4 against 6.4 / 7.6), at 1.5x the time per batch.
# Round 21: a pose critic twice as wide (pose_hidden 64), from scratch: fid_parts val 16.7 / 29.2 at
# batch 800 against 13.4 / 19.3, 6.9 against 6.4 at 1,600 (seed 0); not adopted. A fresh clone's
# `make scene` trains this recipe bit for bit as the resumed rounds did; on test at 500 x 5: exact
# collision 0.074, another view's image 3.31x, Motion FID 3.2x GT's.
# Round 22: the trajectory frame turned to face the way the initial pose does (scene_terms.ground_heading,
# left at its default, false): its people start forwards (0.64 / 0.68 at 1,600 against 0.37 / 0.34; the
# data 0.92) and collide less (val 500 x 5: exact 0.050 / 0.040 against 0.090 / 0.054), but Motion FID
# rises at both seeds (val 8.5 / 8.4 against 7.4 / 7.9; both retrained on an AVX-512 machine).
# Round 23: a per-frame pose critic (model.critic.frame=true, beyond the paper) closes the body's gap in the
# first half at both seeds (fid_parts val 4.6 / 4.9 at batch 800 against 13.4 / 19.3; the recipe ends at
# 6.4 / 7.6). Round 24: trained on to 1,600 it ends at 6.1 / 6.0 (within the seed spread), feet on the floor,
# but its jitter climbs over the scene schedule to 1.74x / 1.76x the data's (val 500 x 5; the wrists): off.
# Round 25: nor for the first half only: switched off (or ramped to 0) after batch 800 the body falls apart.
# Round 26: no single switch of the schedule below carries that jitter; with none switched it climbs 0.3, not 0.7.
# Round 27: a jitter term beside it (scene_terms.jitter_weight=1 from 800) holds it and the body's FID (val 1.31x GT), but the feet slide.
# None of rounds 10-22 touches an 800-batch run, so the recipe trains to 1,600 batches on the `views`
# benchmark (below; `make scene` builds that benchmark and its ERD bundle first):
#   sgm-train experiment=cpu_budget_scene
defaults:
  - cpu_budget
max_batches: 1600            # the schedule's second half; a batch count, not the main job's 15 minutes,
trainer:                     # since the schedule is written in batches (85-105 min of one AVX2 core)
  max_time: "00:06:00:00"    # a guard only: a slow Zen-1 core beside a second run needs 3.4 h (3 h stopped round 24 at 1,420)
data:
  root: data/synth_views     # 112 training images (the default benchmark's 14 taught no scene use: round 3)
model:
  ema:
    decay: 0.995             # reached only at batch 1,790: inside 1,600 batches the warm-up curve (round 17)
  loss:
    path_diversity_weight: 1.0  # from batch 800 the mode-seeking term pushes the paths apart, not the bodies (round 14)
  scene_terms:
    ground_frame: true       # trajectory velocities along the floor
    bev_input: true          # the obstacle field around the start root joins the scene feature
    floor_weight: 10.0
    skate_weight: 2.0
    clearance_weight: 100.0
    clearance_moves: path    # the hinge moves the path around a box, the body is left to the pose critic ...
    clearance_body_frames: 8 # ... but for the first 8 frames (from batch 800, below: round 16)
    pace_weight: 5.0         # keeps the data's walking speed (the hinge is cheapest met by walking less)
    bev:
      signed: true           # the hinge pushes a joint deep inside a box out
  weight_schedules:
    clearance: [[800, 1.0], [1200, 10.0]]  # x1 -> x10 over batches 800-1,200, as the walk is learned (rounds 11-13)
    diversity: [[799, 1.0], [800, 0.0]]    # the term on the whole motion until batch 800 ...
    path_diversity: [[799, 0.0], [800, 1.0], [1200, 10.0]]  # ... then on the path, x1 -> x10 beside the hinge (round 14)
    clearance_body: [[799, 0.0], [800, 1.0]]  # no body frames until batch 800, then 8 (round 16)
