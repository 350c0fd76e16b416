# IPAnema 1 (spatial, 8 cables): hover at the centre; cable 0 breaks after 0.5 s.
cdpr_sim_node:
  ros__parameters:
    robot_file: ipanema1
    initial_pose: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]   # m, rad
    step_size: 0.001
    break_time: 0.5
    break_cable: 0
    max_duration: 2.0

cdpr_force_node:
  ros__parameters:
    robot_file: ipanema1
    control_rate: 2000.0
    method: auto
    p: 20.0
    f_min: 10.0
    f_max: 720.0
    goal_pose: [0.0, 0.0, 0.8, 0.0, 0.0, 0.0]
    zeta: 400.0
    rho0: 0.2
    Dp: 110.0
    zeta_rot: 200.0
    Dp_rot: 40.0
