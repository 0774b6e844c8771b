# foxglove_msgs/msg/Point2
# A position in 2D space (field names as in Foxglove's foxglove_msgs).

# x coordinate
float64 x

# y coordinate
float64 y
