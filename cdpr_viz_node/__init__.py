"""ROS 2 node ``cdpr_viz_node``: the robot as visualization_msgs/MarkerArray (RViz, Foxglove)."""
