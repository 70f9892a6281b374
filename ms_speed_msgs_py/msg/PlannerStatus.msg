# What ms_speed_planner did with one input message: published once for every odometry, Path and
# speed-limit message it takes (and for each watchdog check that finds the odometry stale).
# header.stamp: the input's stamp (the watchdog's: the node clock); header.frame_id: the path's frame.
std_msgs/Header header
uint8 OK=0
uint8 WARN=1
uint8 ERROR=2
# Worst level of this input's handling (diagnostic_msgs/DiagnosticStatus levels)
uint8 level
# The input: odometry, path, speed_limit, road_speed_limits or watchdog
string input
# The input was taken (false: rejected, the message says why)
bool accepted
# A SpeedCommand with this stamp was published
bool ticked
# The planner's mode after this input: waiting, planning, stopping, stopped, stale, fault, error, inactive
string mode
# Human-readable reason (empty when all is well)
string message
# Solver outcome of this tick (meaningful when ticked and mode is planning)
string solver_status
bool solver_success
# none, shifted (previous plan shifted) or deceleration
string fallback
float64 solve_time_ms
int32 iterations
# Where the vehicle is on the path in use [m] (NaN when unknown)
float64 s_m
float64 lateral_offset_m
float64 remaining_m
# The speed bound in force at s: min(v_max, road limit, external limit) [m/s]
float64 speed_limit_mps
# The commanded speed (NaN when not ticked) [m/s] and the passengers' estimated MSI [%]
float64 target_speed_mps
float64 msi_pct
# Poses of the path in use
uint32 path_poses
# Comfort budget (parameter msi_target_pct > 0): the passengers' MSI predicted at arrival [%]; NaN without one
float64 predicted_arrival_msi_pct
# The earliest odometry stamp that makes the next tick [ns]: odometry stamped before it feeds the
# passengers' estimate and gives no command (0: the next odometry taken ticks, or not known here)
int64 tick_due_ns
