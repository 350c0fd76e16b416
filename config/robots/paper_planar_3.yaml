# The paper's planar 3-cable robot (r = 1): paper_r1_frame after its upper-left cable broke.
name: paper_planar_3
description: Planar point mass on three cables (n = 2, m = 3, r = 1), section 4.1.
source: Boumann & Bruckmann, Robotics 2020, 9(2), 41, section 4.1
assumption: >
  Pulleys on the unit square (not printed in the paper); see paper_r1_frame.yaml.
dof: 2
base_anchors:
  - [0.0, 0.0]   # bottom left
  - [1.0, 1.0]   # upper right
  - [1.0, 0.0]   # bottom right
f_min: 5.0       # N
f_max: 150.0     # N
mass: 1.0        # kg
gravity: [0.0, -9.81]
workspace: [[0.0, 1.0], [0.0, 1.0]]

# Winches (assumed, not in the sources): joint names as in a ros2_control winch cell, those
# of the intact robot's winches (its broken winch's joint is missing);
# length_at_zero = the cable length at the workspace centre, rounded to 1 mm.
winches:
  defaults: {drum_radius: 0.03, sign: 1, tension_source: drum_torque}  # m
  cables:
    - {joint: winch_0, length_at_zero: 0.707}  # m
    - {joint: winch_2, length_at_zero: 0.707}  # m
    - {joint: winch_3, length_at_zero: 0.707}  # m
