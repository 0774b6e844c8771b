# foxglove_msgs/msg/Color
# An RGBA colour, each component in [0, 1] (field names as in Foxglove's foxglove_msgs).

float64 r
float64 g
float64 b
float64 a
