# The paper's PROX protocol (Wang et al., CVPR 2021, Sec. 4.1): "split 10 scenes as the training
# set and 2 scenes as the testing set", pre-train on GTA-IM, then fine-tune on PROX. Use with
#   sgm-data source=prox raw=<PROX> out=data/prox prox.smplx_dir=<models> prox.split_file=splits/prox_paper.yaml
#
# The paper does not name its two test scenes. Our choice: MPH1Library and N3OpenArea (one
# library, one open area: two layouts unlike the rest). A scene id is the part of a recording
# name before the first "_" (N3OpenArea_00157_01 -> N3OpenArea); a recording whose scene this
# file does not place stops the conversion with a one-line error. No test_view on PROX.
protocol: wang2021_prox
train_scenes: [BasementSittingBooth, MPH11, MPH112, MPH16, MPH8, N0SittingBooth, N0Sofa, N3Library,
               N3Office, Werkraum]
test_scenes: [MPH1Library, N3OpenArea]
sequences: {}
