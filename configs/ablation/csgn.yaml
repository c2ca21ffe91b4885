# Table 1 row: CSGN (Yan et al. 2019) as the paper's baseline: one joint generator and ONE critic
# over the whole skeleton sequence (motion_critic), conditioned like the others. M=false, D=false,
# P=false, C=false. (csgn_split: the same generator with the trajectory + pose critic pair.)
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
separate: false
depth: false
projection: false
context: false
motion_critic: true
