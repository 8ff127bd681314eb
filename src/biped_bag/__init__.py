"""Bags of the node graph: rosbag2-compatible MCAP recording, reading, recovery, replay and analysis input.

Layers (the lower ones import neither rclpy nor :mod:`biped_ros`):

* :mod:`biped_bag.errors` -- the typed errors;
* :mod:`biped_bag.format` -- the rosbag2 directory layout (``metadata.yaml``), message definitions and
  type hashes, QoS dictionaries (pure Python);
* :mod:`biped_bag.cdr` -- the one CDR decoder of the per-tick messages (``JointState``, ``Imu``);
* :mod:`biped_bag.writer` / :mod:`biped_bag.bag` -- writing, reading and recovering bags (``biped-bag``);
* :mod:`biped_bag.run_reader` -- a walking run as tick-aligned arrays;
* :mod:`biped_bag.recorder`, :mod:`biped_bag.player`, :mod:`biped_bag.replay_compare` -- the rclpy
  nodes and tools (``biped-recorder``, ``biped-bag-play``).
"""
