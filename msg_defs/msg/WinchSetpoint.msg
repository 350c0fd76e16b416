# Cable force setpoints for the winches, published by cdpr_force_node every control cycle.

std_msgs/Header header          # stamp: when this setpoint was computed [ns since epoch]
builtin_interfaces/Time state_stamp  # stamp of the platform state it was computed from [ns since epoch]

float64[] forces                # setpoint force per cable, in [f_min, f_max]; broken cable: exactly 0 [N]
bool[] cable_active             # false for cables removed after a break [-]

uint8 METHOD_PUNCTURE=0
uint8 METHOD_IMPROVED_CLOSED_FORM=1
uint8 METHOD_NEAREST_CORNER=2
uint8 METHOD_SLACK_QP=3
uint8 METHOD_SAFE_HOLD=4        # stale state or singular pose: minimum tensions held
uint8 METHOD_FEASIBILITY_LP=5   # the exact LP feasibility test found what the feasible method missed
uint8 method                    # which method produced the forces [-]
string method_name              # the same as text [-]

bool wrench_met                 # true when A^T f = -w holds (feasible solution) [-]
float64[] desired_wrench        # w the controller asked for (paper sign: A^T f = -w) [N, N m]
float64[] achieved_wrench       # -A^T f produced by the forces (equals w when wrench_met) [N, N m]
float64 residual_norm           # ||A^T f + w|| [N, N m mixed]
float64 compute_time            # time spent in the force distribution for this cycle [s]
uint64 cycle                    # control cycle counter [-]
uint32 param_generation         # accepted parameter changes in force for this cycle [-]
int64 state_source_time         # when the sim published that state (its DDS source timestamp; 0: unknown) [ns since epoch]
