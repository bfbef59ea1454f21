# A robot met an anomaly while executing a skill (robocell's AnomalyEvent).
std_msgs/Header header            # stamp: when it was detected; frame_id: the bridge's frame
string robot
string kind                       # collision | tracking_error | other
string skill                      # empty when unknown
float64 t                         # s into the skill's execution
geometry_msgs/Point position      # end-effector position at detection, m
geometry_msgs/Point[] contact_points
string message
