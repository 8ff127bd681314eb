"""ROS 2 (rclpy) layer of the project: node shells, launcher, message conversions, markers (bags: :mod:`biped_bag`)."""
