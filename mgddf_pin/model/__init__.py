"""The robot: DualArm (URDF -> Pinocchio, the two arms), presets, the start posture, the reach
check.
"""
