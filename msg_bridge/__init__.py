"""ROS messages <-> numpy/domain objects, and rosbag2 (MCAP) bags on rosbags' Jazzy typestore.

The ROS interfaces are SI already (m, rad, ns stamps), so nothing is rescaled: the bridge owns
shapes, frames, joint order (always the caller's) and stamps. Readers (`*_from_msg`) use only
attribute access, so rclpy messages and rosbags-decoded ones go through the same code: offline
identification from a bag runs exactly what the live nodes run. Every value is checked; a
NaN/inf raises errors.InvalidMessageError naming the field. It imports nothing from orthocal_ros.

errors       BridgeError, InvalidMessageError (a ValueError), BagError (an IOError), require_finite
stamps       int ns <-> builtin_interfaces/Time, headers, frames (`base`, `camera`)
fields       finite vectors, unit quaternions
poses        PoseWithCovarianceStamped, PointStamped, PoseStamped, PoseArray
joints       JointState, JointTrajectory (joint names passed by the caller)
diagnostics  DiagnosticStatus <-> (level, name, message, values)
tf           the camera's TransformStamped, TFMessage, rotation <-> quaternion
markers      MarkerArray of plain markers (the visualizer's)
messages     message classes by type name, plain form of any message
cdr          CDR bytes as rosbags serializes them (to_cdr, from_cdr, JointTrajectory)
qos          QoS descriptions <-> rosbags Qos <-> rclpy QoSProfile
bag          BagRecorder (crash safe, thread safe), BagReader / read_bag, recover_bag, bag_info
record       attach_recorder(node, recorder): raw subscriptions feeding a BagRecorder
Submodules are imported on use, so `import msg_bridge.bag` needs no ROS message packages.
"""
