"""The offline workbench: load, identify, validate, diagnose, report (ROS-free)."""
