# Beyond the paper: the spatial 8-cable IPAnema 1 (n = 6, r = 2) loses an upper cable (r = 1).
name: ipanema1_rescue
description: >
  The 25 kg platform works at rest at the frame centre [0, 0, 1] m when upper cable 0
  (anchor [-2, 1.5, 2] m) breaks at t = 0. With 7 cables the static workspace at zero
  orientation shrinks to a region near the floor on the side away from the broken anchor
  (see `scenario workspace`); the goal [0.75, -0.5, 0.4] m lies well inside it (z = 0.4 m
  slice): low, so that the platform stores little potential energy and a further failure
  drops it only 0.4 m, and away from the edges of that region. Gains are scaled to the 25 kg
  mass (zeta rho0 = 500 N far field, critically damped near the goal: Dp = 2 sqrt(zeta m)).
robot: ../robots/ipanema1.yaml
start: {pose: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]}
goal: [0.75, -0.5, 0.4, 0.0, 0.0, 0.0]
break: {time: 0.0, cable: 0}
method: auto
feasible_method: puncture
p: 20
max_force_rate: 0   # the paper's method: no force-rate limit and no blend
blend_margin: 0     # (bench/switches.py compares; the defaults are 3000 N/s and 10 N)
gains: {zeta: 2500.0, rho0: 0.2, Dp: 500.0, zeta_rot: 20.0, rho0_rot: 0.2, Dp_rot: 4.0}
duration: 4.0
dt: 0.001
goal_tolerance: {position: 0.005, speed: 0.05}
workspace:
  grid: [41, 31]
  box: [[-2.0, 2.0], [-1.5, 1.5]]
  pose: [0.0, 0.0, 0.4, 0.0, 0.0, 0.0]   # z = 0.4 m slice at zero orientation
