# The paper's r = 1 rescue (section 4.1): a 4-winch planar robot without its upper-left cable.
cdpr_sim_node:
  ros__parameters:
    robot_file: paper_r1_frame
    initial_pose: [0.35, 0.5]        # m
    initial_velocity: [0.0, 0.0]     # m/s
    step_size: 0.001                 # s
    break_time: 0.0                  # s
    break_cable: 1                   # upper-left winch
    max_duration: 3.0                # s of motion time
    hold_timeout: 60.0               # s
    hold_until_first_setpoint: true
    wait_for_subscribers: 2          # force node + recorder matched before the motion starts
    goal_pose: [0.65, 0.5]           # m: the sim judges the outcome by it (= the force node's)
    lockstep_timeout: 0.02           # s: wait for the controller's answer to each state

cdpr_force_node:
  ros__parameters:
    robot_file: paper_r1_frame
    control_rate: 2000.0             # Hz
    fifo_priority: 40                # real-time loop thread where allowed
    method: auto
    feasible_method: puncture
    p: 20.0
    f_min: 5.0                       # N
    f_max: 150.0                     # N
    goal_pose: [0.65, 0.5]           # m
    zeta: 400.0                      # N/m
    rho0: 0.2                        # m
    Dp: 110.0                        # N s/m

cdpr_viz_node:                       # markers for RViz / Foxglove (config/foxglove/cdpr.json)
  ros__parameters:
    robot_file: paper_r1_frame
    goal_pose: [0.65, 0.5]
    f_min: 5.0
    f_max: 150.0
