# Table 1 row: M=false (separate trajectory/pose generators), D=false (depth supervision),
# P=false (projection critic), C=false (context critic)
name: csgn
separate: false
depth: false
projection: false
context: false
