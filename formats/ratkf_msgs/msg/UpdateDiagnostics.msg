# ratkf_msgs/msg/UpdateDiagnostics
# Diagnostics of one filter update (one landmark at one image).

# Flag bits of `flags`
# r < 1 was applied.
uint8 FLAG_CORRECTED=1
# The cheirality guard shortened the step to keep the point in front of the camera.
uint8 FLAG_CHEIRALITY_GUARD=2
# The update was rejected by the NIS gate (the state is unchanged).
uint8 FLAG_GATED=4
# The point ended behind the current camera.
uint8 FLAG_NEGATIVE_DEPTH=8
# batch only: the multi-view solve did not converge; the landmark keeps its initial state.
uint8 FLAG_NOT_CONVERGED=16

# Track id of the landmark.
uint64 landmark_id

# Innovation z - h before the update (u, v), undistorted image, pixels.
float64[2] innovation

# Normalised innovation squared (innovation^T S^-1 innovation); unitless.
float64 nis

# Per-coordinate correction min(1, tau_u), min(1, tau_v); unitless.
float64[2] r_dims

# Applied coefficient r (after the cheirality guard); 1.0 = no correction.
float64 r

# Depth of the landmark along the optical axis of the current camera, metres,
# before and after the update.
float64 depth_before
float64 depth_after

# Standard deviation of that depth after the update, metres.
float64 sigma_depth

# Bit set of FLAG_*.
uint8 flags
