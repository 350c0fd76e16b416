"""ROS-side tools of the stack: topic table, recorder, bag I/O, replay, what-if, parameter
tool, demo, scenario runner. Import the modules you need (they import rclpy)."""

__all__: list[str] = []
