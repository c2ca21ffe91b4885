# Table 1 row: M=true (separate trajectory/pose generators), D=false (depth supervision),
# P=false (projection critic), C=false (context critic)
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
separate: true
depth: false
projection: false
context: false
motion_critic: false
