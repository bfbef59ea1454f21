# A pose the recovered path must pass at skill time t: a position, and optionally its covariance and an orientation.
float64 t                      # s since the skill's start
geometry_msgs/Point position   # m, in the frame the bridge publishes paths in
float64[] covariance           # empty: robocell's default; 9 values: the position's 3 x 3 covariance, row-major, m^2
geometry_msgs/Quaternion[] orientation  # empty: position only; one: the tool orientation to pass too (skills with orientations)
float64[] orientation_covariance        # empty: robocell's default; 9 values: 3 x 3 of the rotation vector, row-major, rad^2
