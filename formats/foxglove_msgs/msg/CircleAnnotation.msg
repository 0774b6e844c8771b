# foxglove_msgs/msg/CircleAnnotation
# A circle drawn on a 2D image (field names as in Foxglove's foxglove_msgs).

# Time of the image the annotation belongs to.
builtin_interfaces/Time timestamp

# Centre, image coordinates in pixels, origin at the top-left corner of the top-left pixel.
foxglove_msgs/Point2 position

# Diameter, pixels.
float64 diameter

# Stroke thickness, pixels.
float64 thickness

foxglove_msgs/Color fill_color
foxglove_msgs/Color outline_color
