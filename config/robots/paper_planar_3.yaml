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
