# The other reading of section 4.1: "three cables, r = 1" BEFORE the break. The 3-cable robot
# paper_planar_3 then loses one more cable and is left with two (n = 2, m = 2, r = 0).
name: r1_before_r0
description: >
  paper_planar_3 (bottom left, upper right, bottom right) loses its bottom-right cable
  (index 2) at t = 0. With r = 0 the solution space is a single point f0 = -A^-T w; the
  puncture method returns it when it lies inside the box, otherwise the nearest corner
  method blends the four box corners (bounded forces by construction).
robot: ../robots/paper_planar_3.yaml
start: {pose: [0.35, 0.5], velocity: [0.0, 0.0]}
goal: [0.65, 0.5]
break: {time: 0.0, cable: 2}
method: auto
feasible_method: puncture
p: 8
max_force_rate: 0   # the paper's method: no force-rate limit and no blend
blend_margin: 0     # (bench/switches.py compares; the defaults are 3000 N/s and 10 N)
gains: {zeta: 400.0, rho0: 0.2, Dp: 110.0}
duration: 3.0
dt: 0.001
