# Beyond the paper: the r = 2 rescue of r2_rescue.yaml with the slack QP (eq. 10) instead of the nearest corner.
name: r2_rescue_qp
description: >
  Planar 1 kg point mass; the top-left winch (index 1) of the 5-winch paper_r2_frame breaks
  at t = 0, leaving 4 cables (r = 2, paper_planar_4). Start at rest outside the post-break
  static workspace, goal inside it, p = 20, puncture then nearest corner.
robot: ../robots/paper_r2_frame.yaml   # pulley coordinates ASSUMED, see there
start: {pose: [0.35, 0.8], velocity: [0.0, 0.0]}
goal: [0.75, 0.75]
break: {time: 0.0, cable: 1}
method: auto_qp
feasible_method: puncture
p: 20
max_force_rate: 0   # the paper's method: no force-rate limit and no blend
blend_margin: 0     # (bench/switches.py compares; the defaults are 3000 N/s and 10 N)
gains: {zeta: 400.0, rho0: 0.2, Dp: 110.0}
duration: 3.0
dt: 0.001
command_delay: 1
goal_tolerance: {position: 0.005, speed: 0.05}
workspace: {grid: [41, 41]}
qp: {D1: 1.0, D2: 0.001}
