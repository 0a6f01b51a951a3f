"""``localmap foxglove``: the live scan, map and frames in the Foxglove app, without ROS.

It subscribes to ``<prefix>/grid``, ``<prefix>/scan`` and the mapper's status, and serves them
over the Foxglove WebSocket protocol with the Foxglove SDK (the optional extra
``localmap[foxglove]``): ``/local_map`` as ``foxglove.Grid``, ``/scan`` as
``foxglove.LaserScan`` and ``/tf`` as ``foxglove.FrameTransforms``, all protobuf.
:mod:`localmap.foxglove.convert` builds the messages, :mod:`localmap.foxglove.bridge` runs the
server; this package imports neither, so the rest of localmap works without the SDK.
See docs/foxglove.md.
"""
