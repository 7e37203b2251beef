"""The loops that call the step: the offline planner, the MuJoCo closed loop, the ROS 2 node.
"""
