# The speed plan of ms_speed_planner over its NMPC horizon, one entry per node along the road.
# All arrays have the same length (the horizon's nodes), except j_mps3 (one per step: length - 1).
std_msgs/Header header
# Arc length of the nodes along the current path, from the path's first pose [m]
float64[] s_m
# Predicted time from the first node [s]
float64[] t_s
# Planned speed [m/s]
float64[] v_mps
# Planned tangential acceleration [m/s^2]
float64[] a_t_mps2
# Lateral acceleration v^2 * curvature [m/s^2]
float64[] a_n_mps2
# Planned jerk over each step [m/s^3]
float64[] j_mps3
# Predicted instantaneous disturbance h of the UniPG model [1]
float64[] h
# Predicted motion-sickness incidence [%]
float64[] msi_pct
# Name of the cost function in use (min_time, jerk, acceleration, ms, adaptive)
string cost
# True when this plan is a converged solution; false when a fallback is in use
bool success
# none, shifted (previous plan shifted by one step) or deceleration
string fallback
# Wall time of the solve [s]
float64 solve_time_s
