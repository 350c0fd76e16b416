# IPAnema 1 (spatial, 8 cables, n = 6): the platform works at the frame centre when upper
# cable 0 breaks; the force node guides it to a low goal inside the post-break workspace
# (same set-up as config/scenarios/ipanema1_rescue.yaml; gains scaled to the 25 kg mass).
cdpr_sim_node:
  ros__parameters:
    robot_file: ipanema1
    initial_pose: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]   # m, rad
    step_size: 0.001                               # s
    break_time: 0.0                                # s
    break_cable: 0
    max_duration: 4.0                              # s of motion time
    hold_until_first_setpoint: true
    wait_for_subscribers: 2
    goal_pose: [0.75, -0.5, 0.4, 0.0, 0.0, 0.0]    # m, rad: the outcome is judged against it
    lockstep_timeout: 0.02                         # s
    hold_timeout: 60.0                             # s

cdpr_force_node:
  ros__parameters:
    robot_file: ipanema1
    control_rate: 2000.0                           # Hz
    fifo_priority: 40
    method: auto
    p: 20.0
    f_min: 10.0                                    # N
    f_max: 720.0                                   # N
    goal_pose: [0.75, -0.5, 0.4, 0.0, 0.0, 0.0]    # m, rad
    zeta: 2500.0                                   # N/m
    rho0: 0.2                                      # m
    Dp: 500.0                                      # N s/m
    zeta_rot: 20.0                                 # N m/rad
    Dp_rot: 4.0                                    # N m s/rad

cdpr_viz_node:                       # markers for RViz / Foxglove (config/foxglove/cdpr.json)
  ros__parameters:
    robot_file: ipanema1
    goal_pose: [0.75, -0.5, 0.4, 0.0, 0.0, 0.0]
    f_min: 10.0
    f_max: 720.0
