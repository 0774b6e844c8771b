# ratkf_msgs/msg/FrameDiagnostics
# Per-image diagnostics of one method.

# stamp: header stamp of the image; frame_id: camera optical frame of the image.
std_msgs/Header header

# Estimation method name.
string method

# Tracks observed in this image.
uint32 tracked
# Landmarks created at this image (undelayed initialisation).
uint32 initialized
# Landmarks updated at this image (gated updates excluded).
uint32 updated
# Updates of this image with r < 1.
uint32 corrected
# Updates of this image rejected by the NIS gate.
uint32 rejected
# Landmarks with STATUS_DIVERGED so far, this image included.
uint32 diverged_total

# Mean NIS of this image's updates (0 when there are none); unitless.
float64 mean_nis
# Mean applied r of this image's updates (1 when there are none); unitless.
float64 mean_r

# One entry per update (rejected updates included, flagged FLAG_GATED).
ratkf_msgs/UpdateDiagnostics[] updates
