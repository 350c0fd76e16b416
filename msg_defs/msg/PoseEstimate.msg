# The force node's platform pose from forward kinematics of the measured cable lengths
# (state_source: joint_states), one per joint state it used.

std_msgs/Header header          # stamp: the joint state's stamp [ns since epoch]; frame_id: the robot's base frame
float64[] pose                  # x from forward kinematics: position [m], then angles [rad] (dof 3: phi; dof 6: roll, pitch, yaw)
float64[] velocity              # x_dot from the joint velocities (least-squares inverse of the length Jacobian) [m/s, rad/s]
float64 residual_norm           # RMS of the length residuals of the cables used [m]
float64 condition               # condition number of the length Jacobian at the pose [-]
bool converged                  # false: the pose was not used, the node held f_min [-]
uint16 iterations               # Levenberg-Marquardt iterations of this solve [-]
bool cold_start                 # true: solved from the seed grid, not warm from the last pose [-]
bool[] cable_used               # cables whose lengths entered the solve (intact ones) [-]
float64[] tension               # measured cable tension from the joint efforts [N]
string status                   # "ok" or why the pose was not used [-]
