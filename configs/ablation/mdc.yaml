# Table 1 row: M=true (separate trajectory/pose generators), D=true (depth supervision),
# P=false (projection critic), C=true (context critic)
name: mdc
separate: true
depth: true
projection: false
context: true
motion_critic: false
