# The paper's r = 2 rescue (Boumann & Bruckmann 2020, section 4.3): a 5-winch planar robot
# loses its top-left cable; the platform starts outside the post-break workspace and is
# guided to the goal. Standard --ros-args --params-file format.
# Real-time settings for a 2-CPU machine (this VM): the force loop owns CPU 1 and spins 80 %
# of it, everything else shares CPU 0 (docs/performance.md, docs/architecture.md). On other
# machines adapt the cpu_affinity lists; a missing CPU only warns.
cdpr_sim_node:
  ros__parameters:
    robot_file: paper_r2_frame
    initial_pose: [0.35, 0.8]        # m
    initial_velocity: [0.0, 0.0]     # m/s
    step_size: 0.001                 # s (Euler-Cromer, 1 ms)
    break_time: 0.0                  # s: the break has happened when the motion starts
    break_cable: 1                   # top-left winch
    max_duration: 3.0                # s of motion time, then the sim exits
    hold_timeout: 60.0               # s: give up if no controller shows up
    hold_until_first_setpoint: true
    wait_for_subscribers: 2          # force node + recorder matched before the motion starts
    goal_pose: [0.75, 0.75]          # m: the sim judges the outcome by it (= the force node's)
    fifo_priority: 30                # real-time stepping thread: states on time (latency p99 -40 %)
    lockstep_timeout: 0.02           # s: wait for the controller's answer to each state
    cpu_affinity: [0]                # CPU 1 is the force loop's (see cdpr_force_node)
    cpu_latency_limit: 0.0           # s: idle CPUs poll while the run lasts (PM QoS): a halted
                                     # vCPU here woke > 250 us late 4-18 % of the time

cdpr_force_node:
  ros__parameters:
    robot_file: paper_r2_frame
    control_rate: 2000.0             # Hz
    fifo_priority: 40                # real-time loop thread where allowed
    loop_mode: thread                # the loop thread, woken by each new state (state_trigger)
    loop_cpu_affinity: [1]           # the loop on a CPU of its own (a cell: an isolated core)
    cpu_affinity: [0]                # the node's other threads with the sim and the recorder
    busy_wait: true                  # spin before each deadline on that CPU ...
    busy_wait_span: 0.00015          # s: ... an arriving state is seen at once; with the phase
                                     # 60 % of the period (250 us: 80 %, RT-throttled for
                                     # 50 ms beside two CPU hogs)
    output_phase: 0.00015            # s: each setpoint out 150 us after its cycle starts (state
                                     # arrival or deadline): no compute jitter in the stream
                                     # (cell mode: period p99 605-632 -> 526-535 us)
    middleware_fifo_priority: 35     # Fast DDS receive threads: a state wakes the loop on time
    cpu_latency_limit: 0.0           # s: idle CPUs poll (PM QoS; 6.0 -> 0.2 % late cycles here)
    method: auto                     # puncture, nearest corner outside the WFW
    feasible_method: puncture
    p: 20.0
    f_min: 5.0                       # N
    f_max: 150.0                     # N
    goal_pose: [0.75, 0.75]          # m
    zeta: 400.0                      # N/m
    rho0: 0.2                        # m
    Dp: 110.0                        # N s/m
    stale_timeout: 0.05              # s

cdpr_viz_node:                       # markers for RViz / Foxglove (config/foxglove/cdpr.json)
  ros__parameters:
    robot_file: paper_r2_frame
    goal_pose: [0.75, 0.75]          # m
    f_min: 5.0                       # N: cables drawn green ...
    f_max: 150.0                     # N: ... to red
    cpu_affinity: [0]

cdpr_recorder:
  ros__parameters:
    cpu_affinity: [0]
    fifo_priority: 20                # below the sim (30) and the force node (35, 40): beside two
                                     # CPU hogs a normal-priority recorder lost 82 % of the
                                     # setpoints, at 20 none (bench/bag_load.py)
