# foxglove_msgs/msg/TextAnnotation
# A text label drawn on a 2D image (field names as in Foxglove's foxglove_msgs).

# Time of the image the annotation belongs to.
builtin_interfaces/Time timestamp

# Anchor, image coordinates in pixels, origin at the top-left corner of the top-left pixel.
foxglove_msgs/Point2 position

# Text to display.
string text

# Font size, pixels.
float64 font_size

foxglove_msgs/Color text_color
foxglove_msgs/Color background_color
