"""ROS 2 without ROS: robots on a ROS 2 network as driver nodes (extra ``ros2``).

`p3dx.ros2.node` owns the DDS participant and the driver node; `p3dx.ros2.maps` holds the pure
maps between robot states and ROS messages; `p3dx.ros2.messages` the message types as DDS
sees them; `p3dx.ros2.mission` a formation mission on ROS 2. Nothing is imported here: a
caller imports the module it needs (all of them need Cyclone DDS's Python binding).
"""
