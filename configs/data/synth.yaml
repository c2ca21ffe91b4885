# A processed dataset root (sgm-data writes it). Windows: 65 frames, step 5 (paper Sec. 4.1).
root: data/synth_default
batch_size: 32
num_workers: 0
window_length: 65
window_step: 5
crop_px: null        # source crop side in pixels (null = image height)
crop_size: 64        # network input side; the CPU default (paper-scale runs: 128 or more)
train_split: train
val_split: val
test_splits: [test, test_view]
flip: false         # true: the training set also holds every window mirrored (x -> -x, left <-> right)
