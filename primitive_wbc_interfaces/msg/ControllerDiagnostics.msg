# Diagnostics of the whole-body torque controller, published at a reduced rate.
std_msgs/Header header

# paper | consistent | pd
string mode

# Control ticks run and QP solves that fell back to the safe torque.
uint64 ticks
uint64 fallbacks

# ProxSuite status of the last solve (0 = solved); -1 when no QP ran (pd mode).
int32 qp_status

# Cost of the last tick and the median/p99 over the reporting window, microseconds.
float64 tick_us
float64 tick_us_median
float64 tick_us_p99
float64 solve_us

# RMS and max joint tracking error of the last tick, rad.
float64 tracking_error_rms_rad
float64 tracking_error_max_rad

# Reference trajectory progress, s (negative: holding the initial posture).
float64 trajectory_time_s

ContactDiagnostics[] contacts
