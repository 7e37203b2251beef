"""The step's arithmetic compiled with numba: the kernels (one implementation of each formula,
called by the task and limit objects), the fused step (the default step after Pinocchio in one
compiled call) and the raw-memory helpers it reads the controller's buffers with."""
