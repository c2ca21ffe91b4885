# Table 1 row: M=true (separate trajectory/pose generators), D=true (depth supervision),
# P=true (projection critic), C=true (context critic)
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
separate: true
depth: true
projection: true
context: true
motion_critic: false
