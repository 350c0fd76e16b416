# State of the CDPR platform, published by cdpr_sim_node every integration step.
# All quantities in the base frame B (header.frame_id), SI units.

std_msgs/Header header          # stamp: simulation/measurement time of this state [ns since epoch]

geometry_msgs/Pose pose         # position r_P [m]; orientation R_P as quaternion (planar: yaw only)
geometry_msgs/Twist twist       # linear velocity [m/s]; angular velocity [rad/s]
geometry_msgs/Accel accel       # linear acceleration [m/s^2]; angular acceleration [rad/s^2]

float64[] rpy                   # orientation as roll, pitch, yaw [rad] (the model's coordinates, eq. 1)
float64[] rpy_rate              # time derivative of rpy [rad/s]
uint8 dof                       # degrees of freedom n of the model: 2, 3 or 6 [-]
bool[] cable_intact             # one entry per cable: false once that cable has broken
float64[] applied_forces        # cable forces the simulator applied in this step [N]
uint64 step                     # integration step counter [-]

# The drive side (what the simulated winch drives did in this step):
float64 command_age             # simulated time between the state the applied setpoint was computed from and the state this step started from [s]; 0 in lockstep; -1: no setpoint applied (hold or fault reaction)
uint8 DRIVE_WAITING=0           # before the first setpoint: platform held, or hanging in f_min
uint8 DRIVE_ACTIVE=1            # applying a fresh controller setpoint
uint8 DRIVE_FAULT=2             # drive watchdog tripped: no fresh setpoint for command_timeout; fault_reaction applied
uint8 drive_state               # one of DRIVE_* [-]
