# foxglove_msgs/msg/PointsAnnotation
# Points or lines drawn on a 2D image (field names as in Foxglove's foxglove_msgs).

# Time of the image the annotation belongs to.
builtin_interfaces/Time timestamp

# Annotation types
uint8 UNKNOWN=0
# Separate points.
uint8 POINTS=1
# Closed polygon.
uint8 LINE_LOOP=2
# Connected segments 0-1, 1-2, ...
uint8 LINE_STRIP=3
# Separate segments 0-1, 2-3, ...
uint8 LINE_LIST=4

# One of the types above.
uint8 type

# Image coordinates in pixels, origin at the top-left corner of the top-left pixel.
foxglove_msgs/Point2[] points

# Outline colour.
foxglove_msgs/Color outline_color

# Per-point colours (POINTS) or per-segment colours (LINE_*); may be empty.
foxglove_msgs/Color[] outline_colors

# Fill colour.
foxglove_msgs/Color fill_color

# Stroke thickness (or point size), pixels.
float64 thickness
