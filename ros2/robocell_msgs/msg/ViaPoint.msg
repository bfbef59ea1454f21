# A position the recovered path must pass at skill time t.
float64 t                      # s since the skill's start
geometry_msgs/Point position   # m, in the frame the bridge publishes paths in
