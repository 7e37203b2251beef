"""ROS 2 live: the controller driven by a robot's messages (live), the node's DDS loop (node), the
MuJoCo robot over DDS (sim_bridge).
"""
