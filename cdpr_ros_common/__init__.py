"""ROS 2 plumbing both nodes share: the topic and QoS table (:mod:`.topics`), parameter
specs as data (:mod:`.ros_params`), CPU affinity, SCHED_FIFO and thread names
(:mod:`.realtime`), and the compiled take/publish on the rcl handles (:mod:`.rt_io`,
``csrc/rt_io.c``).

Import the modules you need: :mod:`.topics` and :mod:`.ros_params` import rclpy and
rcl_interfaces, :mod:`.rt_io` loads rclpy when it binds a node's handles; the package
itself imports nothing.
"""
