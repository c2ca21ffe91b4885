# Table 1 row: M=true (separate trajectory/pose generators), D=true (depth supervision),
# P=true (projection critic), C=false (context critic)
name: mdp
separate: true
depth: true
projection: true
context: false
motion_critic: false
