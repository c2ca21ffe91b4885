# Table 1 row: M=true (separate trajectory/pose generators), D=false (depth supervision),
# P=false (projection critic), C=false (context critic)
name: m
separate: true
depth: false
projection: false
context: false
motion_critic: false
