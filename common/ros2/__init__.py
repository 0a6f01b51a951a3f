"""ROS 2 without ROS: our messages as ROS 2 types, in CDR, on the keys zenoh-bridge-ros2dds maps
to ROS 2 topics, or on rmw_zenoh's own. One module per concern:

- :mod:`~common.ros2.schema`: how a message type is declared, and the ``.msg`` text from it;
- :mod:`~common.ros2.messages`: the message types (LaserScan, OccupancyGrid, TFMessage and
  what they nest), declared once;
- :mod:`~common.ros2.cdr`: the CDR codec (sans-I/O, NumPy), driven by those declarations;
- :mod:`~common.ros2.typehash`: REP-2011 type descriptions and RIHS01 hashes from them;
- :mod:`~common.ros2.conversions`: Scan v1 ↔ LaserScan, Grid v1 ↔ OccupancyGrid, a mount pose →
  TFMessage;
- :mod:`~common.ros2.keys`: the bridge keys, namespaces and the Zenoh encoding;
- :mod:`~common.ros2.rmw_zenoh`: rmw_zenoh's keys, liveliness tokens (node, publishers), QoS
  component and attachment, for ROS 2 nodes on rmw_zenoh with no bridge;
- :mod:`~common.ros2.copies`: a topic's copies on the bridge key and/or rmw_zenoh's;
- :mod:`~common.ros2.options`: the services' ``--ros2``, ``--ros2-namespace``, ``--ros2-node``,
  ``--ros-domain-id`` and ``--no-ros2`` options.
"""
