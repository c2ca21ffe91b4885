# One joint generator (no M) trained against the separate trajectory and pose critics of the M
# rows: half of what M adds (the CSGN row of earlier revisions). D=false, P=false, C=false.
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
separate: false
depth: false
projection: false
context: false
motion_critic: false
