# foxglove_msgs/msg/ImageAnnotations
# Annotations for a 2D image (field names as in Foxglove's foxglove_msgs).

foxglove_msgs/CircleAnnotation[] circles
foxglove_msgs/PointsAnnotation[] points
foxglove_msgs/TextAnnotation[] texts
