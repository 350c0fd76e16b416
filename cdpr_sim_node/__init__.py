"""The simulator node (:mod:`.node`, rclpy) around the platform dynamics of
:mod:`cdpr_core.dynamics` (eq. 4, Euler–Cromer).

Importing the package imports nothing else, so DDS-free tools can use the dynamics from
:mod:`cdpr_core` without rclpy.
"""
