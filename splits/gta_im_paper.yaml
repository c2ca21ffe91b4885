# The paper's GTA-IM protocol (Wang et al., CVPR 2021, Sec. 4.1), as a split file for
#   sgm-data source=gta_im raw=<GTA-IM> out=data/gta_im gta_im.split_file=splits/gta_im_paper.yaml
#
# The paper: "70 sequences in 6 scenes as the training set and 30 sequences in 3 scenes as the
# testing set ... Two scenes in the testing set are also shared with the training set [seen from]
# different camera viewpoints, and one scene is exclusive." So 7 distinct rooms: 6 train rooms,
# 1 exclusive test room (split `test`), and in 2 of the train rooms some sequences (other
# camera viewpoints) held out as `test_view`.
#
# The paper does not name its rooms. Our choice: the seven room ids that public GTA-IM code
# uses (ContAwareMotionPred's GTA-IM loader: r001 r002 r003 r006 r010 r011 r013), with r013 as
# the exclusive test room and r003, r010 as the seen test rooms. Room ids are read from each
# sequence's realtimeinfo.gz ['setting']['room'] (an integer n becomes "r%03d") or given with
# gta_im.scenes=<mapping>. A converted sequence whose room this file does not place stops the
# conversion with a one-line error listing it; edit the lists if your release's rooms differ.
protocol: wang2021_gta_im
train_scenes: [r001, r002, r003, r006, r010, r011]
test_scenes: [r013]
test_view:
  scenes: [r003, r010]
  # Last ceil(fraction * n) sequences of each such room, by name (= capture time), go to test_view.
  fraction: 0.5
# Per-sequence overrides, split -> sequence names (e.g. to reproduce an exact list of test views,
# or to hold out a val split): {val: [...], test_view: [...]}
sequences: {}
