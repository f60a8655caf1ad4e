<?xml version="1.0" encoding="UTF-8"?>
<!-- Access control for the orthocal node graph: one SROS2 enclave per node, each allowed
     exactly the topics it publishes and subscribes and the services it serves, plus what
     every rclpy node uses (rosout, parameter_events, clock, its parameter and type
     description services). sros2 policy format 0.2.0 (policy.xsd); generate the DDS
     permissions with `ros2 security create_permission KEYSTORE /orthocal/NODE this-file`.
     Services are not allowed to be requested (but the calibrator's FollowJointTrajectory goals,
     an action's services): add an enclave for the operator's client. -->
<policy version="0.2.0">
  <enclaves>
    <!-- simulated encoders: joint_states at 100 Hz and the true pose, driven by target -->
    <enclave path="/orthocal/encoder_sim">
      <profiles>
        <profile ns="/orthocal" node="encoder_sim">
          <topics publish="ALLOW">
            <topic>/orthocal/joint_states</topic>
            <topic>/orthocal/sim/true_pose</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/orthocal/target</topic>
            <topic>/orthocal/joint_trajectory_controller/joint_trajectory</topic>
          </topics>
          <!-- joint_trajectory_controller's action, served as the controller does -->
          <actions execute="ALLOW">
            <action>/orthocal/joint_trajectory_controller/follow_joint_trajectory</action>
          </actions>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/encoder_sim/describe_parameters</service>
            <service>/orthocal/encoder_sim/get_parameter_types</service>
            <service>/orthocal/encoder_sim/get_parameters</service>
            <service>/orthocal/encoder_sim/get_type_description</service>
            <service>/orthocal/encoder_sim/list_parameters</service>
            <service>/orthocal/encoder_sim/set_parameters</service>
            <service>/orthocal/encoder_sim/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- simulated camera: board_pose (model mode) or image_raw + camera_info (vision mode) -->
    <enclave path="/orthocal/camera_sim">
      <profiles>
        <profile ns="/orthocal" node="camera_sim">
          <topics publish="ALLOW">
            <topic>/orthocal/board_pose</topic>
            <topic>/orthocal/image_raw</topic>
            <topic>/orthocal/camera_info</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/orthocal/sim/true_pose</topic>
          </topics>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/camera_sim/describe_parameters</service>
            <service>/orthocal/camera_sim/get_parameter_types</service>
            <service>/orthocal/camera_sim/get_parameters</service>
            <service>/orthocal/camera_sim/get_type_description</service>
            <service>/orthocal/camera_sim/list_parameters</service>
            <service>/orthocal/camera_sim/set_parameters</service>
            <service>/orthocal/camera_sim/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- measures board_pose in image_raw (vision mode); image_recorded is the decimated copy -->
    <enclave path="/orthocal/board_detector">
      <profiles>
        <profile ns="/orthocal" node="board_detector">
          <topics publish="ALLOW">
            <topic>/orthocal/board_pose</topic>
            <topic>/orthocal/camera_status</topic>
            <topic>/orthocal/image_recorded</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/orthocal/camera_info</topic>
            <topic>/orthocal/image_raw</topic>
          </topics>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/board_detector/describe_parameters</service>
            <service>/orthocal/board_detector/get_parameter_types</service>
            <service>/orthocal/board_detector/get_parameters</service>
            <service>/orthocal/board_detector/get_type_description</service>
            <service>/orthocal/board_detector/list_parameters</service>
            <service>/orthocal/board_detector/set_parameters</service>
            <service>/orthocal/board_detector/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- plans the pose set on plan_poses and latches it on planned_poses -->
    <enclave path="/orthocal/planner">
      <profiles>
        <profile ns="/orthocal" node="planner">
          <topics publish="ALLOW">
            <topic>/orthocal/planned_poses</topic>
            <topic>/orthocal/next_pose</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/orthocal/calibration_status</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/plan_poses</service>
            <service>/orthocal/next_pose</service>
          </services>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/planner/describe_parameters</service>
            <service>/orthocal/planner/get_parameter_types</service>
            <service>/orthocal/planner/get_parameters</service>
            <service>/orthocal/planner/get_type_description</service>
            <service>/orthocal/planner/list_parameters</service>
            <service>/orthocal/planner/set_parameters</service>
            <service>/orthocal/planner/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- runs the calibration (calibrate, identify, qualify_noise) and records the bag; image_recorded when bringup remaps image_raw to it -->
    <enclave path="/orthocal/calibrator">
      <profiles>
        <profile ns="/orthocal" node="calibrator">
          <topics publish="ALLOW">
            <topic>/orthocal/target</topic>
            <topic>/orthocal/joint_trajectory_controller/joint_trajectory</topic>
            <topic>/orthocal/calibration_status</topic>
            <topic>/orthocal/calibration</topic>
            <topic>/tf_static</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/orthocal/planned_poses</topic>
            <topic>/orthocal/target</topic>
            <topic>/orthocal/joint_states</topic>
            <topic>/orthocal/board_pose</topic>
            <topic>/orthocal/image_raw</topic>
            <topic>/orthocal/image_recorded</topic>
            <topic>/orthocal/camera_info</topic>
            <topic>/orthocal/camera_status</topic>
            <!-- other calibrators' statuses: a second suite in the domain -->
            <topic>/orthocal/calibration_status</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/calibrate</service>
            <service>/orthocal/identify</service>
            <service>/orthocal/qualify_noise</service>
            <service>/orthocal/validate</service>
            <service>/orthocal/cancel</service>
          </services>
          <!-- command_interface action: the goals, and the controller's words on /rosout -->
          <actions call="ALLOW">
            <action>/orthocal/joint_trajectory_controller/follow_joint_trajectory</action>
          </actions>
          <topics subscribe="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/calibrator/describe_parameters</service>
            <service>/orthocal/calibrator/get_parameter_types</service>
            <service>/orthocal/calibrator/get_parameters</service>
            <service>/orthocal/calibrator/get_type_description</service>
            <service>/orthocal/calibrator/list_parameters</service>
            <service>/orthocal/calibrator/set_parameters</service>
            <service>/orthocal/calibrator/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- orthocal replay: republishes what a run bag can hold (node bag_replay in /) -->
    <enclave path="/orthocal/visualizer">
      <profiles>
        <profile ns="/orthocal" node="visualizer">
          <topics publish="ALLOW">
            <topic>/orthocal/markers/workspace</topic>
            <topic>/orthocal/markers/poses</topic>
            <topic>/orthocal/markers/target</topic>
            <topic>/orthocal/markers/samples</topic>
            <topic>/orthocal/markers/validation</topic>
            <topic>/orthocal/markers/drift</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/orthocal/planned_poses</topic>
            <topic>/orthocal/target</topic>
            <topic>/orthocal/calibration_status</topic>
          </topics>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/orthocal/visualizer/describe_parameters</service>
            <service>/orthocal/visualizer/get_parameter_types</service>
            <service>/orthocal/visualizer/get_parameters</service>
            <service>/orthocal/visualizer/get_type_description</service>
            <service>/orthocal/visualizer/list_parameters</service>
            <service>/orthocal/visualizer/set_parameters</service>
            <service>/orthocal/visualizer/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/orthocal/bag_replay">
      <profiles>
        <profile ns="/" node="bag_replay">
          <topics publish="ALLOW">
            <topic>/orthocal/planned_poses</topic>
            <topic>/tf_static</topic>
            <topic>/orthocal/target</topic>
            <topic>/orthocal/joint_trajectory_controller/joint_trajectory</topic>
            <topic>/orthocal/joint_states</topic>
            <topic>/orthocal/board_pose</topic>
            <topic>/orthocal/calibration_status</topic>
            <topic>/orthocal/calibration</topic>
            <topic>/orthocal/image_raw</topic>
            <topic>/orthocal/image_recorded</topic>
            <topic>/orthocal/camera_info</topic>
            <topic>/orthocal/camera_status</topic>
          </topics>
          <!-- common to every node: logging, time, parameters -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>/bag_replay/describe_parameters</service>
            <service>/bag_replay/get_parameter_types</service>
            <service>/bag_replay/get_parameters</service>
            <service>/bag_replay/get_type_description</service>
            <service>/bag_replay/list_parameters</service>
            <service>/bag_replay/set_parameters</service>
            <service>/bag_replay/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
