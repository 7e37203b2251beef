"""The control step: the controller, its configuration, its tasks and limits, the schemes, the
solvers and the compiled fused step.
"""
