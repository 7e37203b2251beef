"""Files and wire formats: task files, the embedded humanoid's set-up, the run record and its
metrics, export to CSV / MCAP / ROS 2 bags, ROS 2's message types.
"""
