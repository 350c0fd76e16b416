# The paper's planar 4-cable robot (r = 2): paper_r2_frame after its top-left cable broke.
name: paper_planar_4
description: Planar point mass on four cables (n = 2, m = 4, r = 2), section 4.3.
source: Boumann & Bruckmann, Robotics 2020, 9(2), 41, section 4.3
assumption: Pulley coordinates assumed (not printed in the paper); see paper_r2_frame.yaml.
dof: 2
base_anchors:
  - [0.0, 0.0]   # bottom left
  - [0.5, 1.0]   # top middle
  - [1.0, 1.0]   # top right
  - [1.0, 0.0]   # bottom right
f_min: 5.0       # N
f_max: 150.0     # N
mass: 1.0        # kg
gravity: [0.0, -9.81]
workspace: [[0.0, 1.0], [0.0, 1.0]]
