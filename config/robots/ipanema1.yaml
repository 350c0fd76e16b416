# IPAnema 1, spatial 6-DOF CDPR with 8 cables (r = 2).
name: ipanema1
description: Fraunhofer IPA IPAnema 1 frame (4 m x 3 m x 2 m), 8 cables, spatial platform.
source: >
  Pott et al., "IPAnema: A family of cable-driven parallel robots for industrial
  applications", CableCon 2012, MMS vol. 12, pp. 119-134; coordinates as in CASPR
  (darwinlau/CASPR, SCDM/spatial_manipulators/IPAnema_1) and WireX config/robots/IPAnema.wcrfx.
assumption: >
  f_min = 10 N (CASPR uses 0 N; a CDPR needs some tension). The inertia tensor is not in
  those sources: we use a 25 kg, 0.12 m x 0.12 m x 0.05 m homogeneous box.
dof: 6
base_anchors:
  - [-2.0,  1.5, 2.0]
  - [ 2.0,  1.5, 2.0]
  - [ 2.0, -1.5, 2.0]
  - [-2.0, -1.5, 2.0]
  - [-2.0,  1.5, 0.0]
  - [ 2.0,  1.5, 0.0]
  - [ 2.0, -1.5, 0.0]
  - [-2.0, -1.5, 0.0]
platform_anchors:
  - [-0.06,  0.06, 0.0]
  - [ 0.06,  0.06, 0.0]
  - [ 0.06, -0.06, 0.0]
  - [-0.06, -0.06, 0.0]
  - [-0.06,  0.06, 0.0]
  - [ 0.06,  0.06, 0.0]
  - [ 0.06, -0.06, 0.0]
  - [-0.06, -0.06, 0.0]
f_min: 10.0      # N
f_max: 720.0     # N
mass: 25.0       # kg
inertia: [[0.0352, 0.0, 0.0], [0.0, 0.0352, 0.0], [0.0, 0.0, 0.06]]  # kg m^2
gravity: [0.0, 0.0, -9.81]
workspace: [[-2.0, 2.0], [-1.5, 1.5], [0.0, 2.0]]

# Winches (assumed, not in the sources): joint names as in a ros2_control winch cell;
# length_at_zero = the cable length at the workspace centre, rounded to 1 mm.
winches:
  defaults: {drum_radius: 0.05, sign: 1, tension_source: drum_torque}  # m
  cables:
    - {joint: winch_0, length_at_zero: 2.615}  # m
    - {joint: winch_1, length_at_zero: 2.615}  # m
    - {joint: winch_2, length_at_zero: 2.615}  # m
    - {joint: winch_3, length_at_zero: 2.615}  # m
    - {joint: winch_4, length_at_zero: 2.615}  # m
    - {joint: winch_5, length_at_zero: 2.615}  # m
    - {joint: winch_6, length_at_zero: 2.615}  # m
    - {joint: winch_7, length_at_zero: 2.615}  # m
