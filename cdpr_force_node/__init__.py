"""The force node: the 2 kHz ROS 2 node (:mod:`.node`) and its parameter specs
(:mod:`.params`) around the ROS-free core, :mod:`cdpr_core`.

Importing the package imports nothing else (:mod:`.node` imports rclpy).
"""
