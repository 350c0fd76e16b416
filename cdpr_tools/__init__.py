"""Offline and operator tools of the stack: recorder, bag I/O, bag info, replay, what-if,
parameter tool, demo, run analysis and the scenario runner (:mod:`.scenario`). Import the
modules you need (most import rclpy)."""

__all__: list[str] = []
