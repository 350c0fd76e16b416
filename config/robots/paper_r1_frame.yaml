# Planar point-mass CDPR of Boumann & Bruckmann 2020, section 4.1 (r = 1 after the break).
name: paper_r1_frame
description: >
  Four winches, numbered clockwise from the bottom left as in the paper's Fig. 4; the
  upper-left winch (index 1) breaks, leaving the 3-cable, r = 1 robot of section 4.1
  (config/robots/paper_planar_3.yaml).
source: Boumann & Bruckmann, Robotics 2020, 9(2), 41, section 4.1 (limits, mass, gravity)
assumption: >
  The pulley coordinates are not printed in the paper (only drawn in Fig. 4). We assume
  the unit square: it keeps the start [0.35, 0.5] m outside and the goal [0.65, 0.5] m
  inside the post-break static workspace, as the paper states.
dof: 2
base_anchors:
  - [0.0, 0.0]   # 0: bottom left
  - [0.0, 1.0]   # 1: upper left (breaks)
  - [1.0, 1.0]   # 2: upper right
  - [1.0, 0.0]   # 3: bottom right
f_min: 5.0       # N
f_max: 150.0     # N
mass: 1.0        # kg
gravity: [0.0, -9.81]
workspace: [[0.0, 1.0], [0.0, 1.0]]

# Winches (assumed, not in the sources): joint names as in a ros2_control winch cell;
# length_at_zero = the cable length at the workspace centre, rounded to 1 mm.
winches:
  defaults: {drum_radius: 0.03, sign: 1, tension_source: drum_torque}  # m
  cables:
    - {joint: winch_0, length_at_zero: 0.707}  # m
    - {joint: winch_1, length_at_zero: 0.707}  # m
    - {joint: winch_2, length_at_zero: 0.707}  # m
    - {joint: winch_3, length_at_zero: 0.707}  # m
