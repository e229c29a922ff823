"""The control loop for a real arm: sources, drivers, watchdog; ROS 2 bags and the Rerun view."""
