# Section 4.1/4.2 and Fig. 4 of Boumann & Bruckmann 2020: r = 1 rescue after a cable break.
name: r1_rescue
description: >
  Planar 1 kg point mass; the upper-left winch (index 1) of paper_r1_frame breaks at t = 0,
  leaving the 3-cable, r = 1 robot (paper_planar_3). The platform starts at rest outside
  the post-break static workspace and is pulled to a rescue goal by the attractive
  potential field of eq. (14) with damping (eq. 15); puncture first, nearest corner when
  puncture finds nothing (the paper's method).
robot: ../robots/paper_r1_frame.yaml   # pulley coordinates ASSUMED (unit square), see there
start: {pose: [0.35, 0.5], velocity: [0.0, 0.0]}
goal: [0.65, 0.5]
break: {time: 0.0, cable: 1}
method: auto
feasible_method: puncture
p: 8
max_force_rate: 0   # the paper's method: no force-rate limit and no blend
blend_margin: 0     # (bench/switches.py compares; the defaults are 3000 N/s and 10 N)
gains: {zeta: 400.0, rho0: 0.2, Dp: 110.0}
duration: 3.0
dt: 0.001
command_delay: 1
goal_tolerance: {position: 0.005, speed: 0.05}
sweep: {p: [4, 8, 10, 20, 25, 50, 100, 200, 500, 1000, 10000]}
workspace: {grid: [41, 41]}
timing: {repeats: 5}
paper:
  figure: 4
  claims:
    - overshoot falls as p rises
    - t_end falls by more than a fifth from p = 4 to p = 10
    - barely any change of t_end for p >= 25
  timing_mean_us: {nearest_corner: 54.5, puncture: 48.8}
  timing_p: 8
