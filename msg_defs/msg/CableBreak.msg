# A cable broke (or was cut on request). Published reliable + transient-local so late joiners see it.

std_msgs/Header header          # stamp: time of the break [ns since epoch]
uint16 cable_index              # zero-based index of the broken cable (0 .. m-1) [-]
string reason                   # e.g. "scheduled", "requested", "overload"
