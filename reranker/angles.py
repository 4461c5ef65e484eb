"""The thresholds of the rotation logarithm, shared by its numpy form (``reranker.kinematics.log3``) and the
compiled IK kernel (``reranker.ik_kernel``), so that the two branch at the same angles. A leaf module: the
kernel reads them without importing ``reranker.kinematics``, which imports the kernel for its compiled frames."""

SMALL_ANGLE = 1e-6  # [rad] below this log3 uses its Taylor expansion
NEAR_PI = 1e-4  # [rad] within this of pi log3 reads the axis from the symmetric part of R
