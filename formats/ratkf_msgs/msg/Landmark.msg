# ratkf_msgs/msg/Landmark
# One estimated landmark (a tracked image feature) with its position uncertainty.
# The frame of `position` and `covariance` is the header.frame_id of the enclosing
# LandmarkArray (the world frame of the run, e.g. "odom").

# Status values
# Seen in the latest image of its track (the track is alive).
uint8 STATUS_TRACKED=0
# The track ended (the feature was lost); the estimate is frozen.
uint8 STATUS_LOST=1
# The estimate diverged (e.g. the point fell behind a camera); not to be trusted.
uint8 STATUS_DIVERGED=2

# Track id, unique in the run.
uint64 id

# Estimated position, world frame, metres.
geometry_msgs/Point position

# Row-major 3x3 position covariance, world frame axes, m^2.
float64[9] covariance

# One of STATUS_*.
uint8 status

# Images the track was seen in, the first included.
uint32 sightings

# Filter updates applied (gated updates excluded).
uint32 updates

# Header stamp of the image of the first sighting.
builtin_interfaces/Time first_stamp

# Raw (distorted) pixel of the first sighting; OpenCV convention: the centre of the
# top-left pixel is (0, 0); u to the right, v down; pixels.
float32 first_u
float32 first_v

# Correction coefficient r of the latest update (1.0 = no correction; see the paper).
float64 last_r

# Normalised innovation squared of the latest update (0 before any update); unitless.
float64 nis
