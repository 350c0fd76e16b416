# Planar point-mass CDPR of Boumann & Bruckmann 2020, section 4.3 (r = 2 after the break).
name: paper_r2_frame
description: >
  Five winches, numbered clockwise from the bottom left; the top-left winch (index 1)
  breaks, leaving the 4-cable, r = 2 robot of section 4.3 (paper_planar_4.yaml).
source: Boumann & Bruckmann, Robotics 2020, 9(2), 41, section 4.3 (start, goal, p = 20)
assumption: >
  Pulley coordinates are not printed (only drawn in Fig. 5). We read "m = 4, r = 2" as the
  robot after the break and assume a unit square with a fifth pulley at the top middle: it
  keeps the start [0.35, 0.8] m outside and the goal [0.75, 0.75] m inside the post-break
  static workspace. (On the plain unit square with its top-left cable broken, the goal
  [0.75, 0.75] m is outside the static workspace, so the other reading does not fit.)
dof: 2
base_anchors:
  - [0.0, 0.0]   # 0: bottom left
  - [0.0, 1.0]   # 1: top left (breaks)
  - [0.5, 1.0]   # 2: top middle
  - [1.0, 1.0]   # 3: top right
  - [1.0, 0.0]   # 4: bottom right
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
    - {joint: winch_2, length_at_zero: 0.500}  # m
    - {joint: winch_3, length_at_zero: 0.707}  # m
    - {joint: winch_4, length_at_zero: 0.707}  # m
