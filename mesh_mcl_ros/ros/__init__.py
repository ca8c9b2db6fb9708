"""ROS 2 boundary of mesh_mcl_ros: the only package that imports rclpy or message types.

* :mod:`.pointcloud2` -- ``sensor_msgs/PointCloud2`` <-> numpy (any layout), duck-typed so it
  also reads the message objects of ``rosbags``;
* :mod:`.readers` -- duck-typed message readers (stamps, poses, odometry), no ROS import;
* :mod:`.conversions` -- filter estimates, particles, MoG and counters -> ROS messages;
* :mod:`.parameters` -- every Config field declared as a ROS parameter;
* :mod:`.qos` -- the QoS profiles of every topic (nav2_amcl's where it has one);
* :mod:`.localizer_node` -- the ``localizer`` executable (thin glue around
  :class:`mesh_mcl_ros.localizer.Localizer`);
* :mod:`.bag_io` -- ROS 1 ``.bag``, ROS 2 ``.mcap`` / ``.db3`` reading and writing (rosbags;
  imports no rclpy, so the offline commands work without a middleware);
* :mod:`.replay` -- the ``replay`` executable (a bag through rclpy publishers, ``/clock``).
"""
