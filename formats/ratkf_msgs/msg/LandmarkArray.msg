# ratkf_msgs/msg/LandmarkArray
# A set of landmarks estimated by one method.

# stamp: header stamp of the image the estimates refer to;
# frame_id: world frame of the positions and covariances (e.g. "odom").
std_msgs/Header header

# Estimation method name (ekf, rational, ukf, idp, idp-rational).
string method

# The landmarks, ordered by id.
ratkf_msgs/Landmark[] landmarks
