"""ROS messages <-> numpy/domain objects, and rosbag2 (MCAP) bags on rosbags' Jazzy typestore.

convert  messages <-> numpy (frames, shapes, stamps; the only place units could change)
qos      QoS descriptions <-> rosbags Qos <-> rclpy QoSProfile
bag      BagRecorder (crash safe, thread safe), BagReader / read_bag, recover_bag, bag_info
cdr      CDR bytes of own messages as rosbags serializes them (JointTrajectory)
record   attach_recorder(node, recorder): raw subscriptions feeding a BagRecorder
Submodules are imported on use, so `import msg_bridge.bag` needs no ROS message packages.
"""
