"""``timesight ros-bridge``: a ROS 2 robot's camera, depth, intrinsics and tf in; RGBDFrame and RobotState out."""
