# Default parameters of the orthocal nodes (standard ros__parameters layout, namespace /orthocal).
#   orthocal bringup --params config/orthocal.yaml          (all nodes, one process each)
#   orthocal run calibrator --ros-args --params-file config/orthocal.yaml
# Units SI (m, rad, s). Keep `mechanism`, `configuration` and `chains` equal across nodes.
/orthocal/encoder_sim:
  ros__parameters:
    mechanism: orthoglide    # orthoglide, delta, linear_delta or a mechanism file (read only)
    seed: 0                 # true geometry + encoder noise
    perturbation: 1.0       # x (2 mm on L and MB', 1 deg on psi/theta), 1 sigma per parameter
    rate_hz: 100.0          # joint_states and sim/true_pose
    max_speed: 0.1          # m/s, peak Cartesian speed of a move
    encoder_sigma: 1.0e-5   # m
    trajectory_topic: joint_trajectory_controller/joint_trajectory   # joint command (read only)
    base_frame: base        # frame of target and sim/true_pose (read only; bringup --namespace cell1: cell1/base)
    # joint_names: [x_axis, y_axis, z_axis]   # default: the mechanism's joints
    position_limit: 0.0     # m, follow_joint_trajectory goals beyond +-this are rejected (0 = no limit)
    tracking_error: 0.0     # m, injected servo error on action goals (what their tolerances see)
    model_file: ""          # the controller's model for Cartesian targets: a result YAML; "" = a-priori
    drift_leg_m: [0.0, 0.0, 0.0]   # m, true leg length change per chain (x, y, z), applied when set
    drift_rate_leg_m_s: [0.0, 0.0, 0.0]   # m/s, true leg length ramp per chain from when set (held at +-5 mm total)
/orthocal/camera_sim:
  ros__parameters:
    mechanism: orthoglide    # orthoglide, delta, linear_delta or a mechanism file (read only)
    configuration: 1        # 1: cube, sigma_xy 0.13-0.23 mm; 2: singularity-bounded, 5x slope
    rate_hz: 30.0           # board_pose
    seed: 0
    base_frame: base        # frame sim/true_pose must be in (read only)
    camera_frame: camera    # frame of board_pose, image_raw, camera_info (read only; bringup --namespace cell1: cell1/camera)
    orientation_sigma: 0.0008726646259971648   # rad (0.05 deg)
    # vision mode: renders image_raw + camera_info like a driver (board_detector measures)
    mode: model             # model (noise model, default) or vision
    vision_rate_hz: 12.0    # frames/s in vision mode (sustained with the other nodes running)
    board_mounting: fixed   # fixed: square to the optical axis; line_of_sight: faces the camera
    blur_sigma_px: 0.8      # Gaussian lens blur, px
    pixel_noise: 2.0        # sensor noise, grey levels (8 bit)
    fx: 660.0               # intrinsics, px (1280 x 1024, 3.5 mm lens, 5.3 um pixels)
    fy: 660.0
    cx: 639.5
    cy: 511.5
    width: 1280
    height: 1024
    distortion: [-0.1, 0.02, 0.0, 0.0, 0.0]   # plumb_bob k1 k2 p1 p2 k3
    vision_worker: true     # frames rendered in a worker process (keeps executor and GIL free)
/orthocal/board_detector:   # started by bringup when camera_sim is in vision mode
  ros__parameters:
    board_cols: 9           # inner corners
    board_rows: 6
    square_size: 0.015      # m
    detector: classic       # classic, adaptive (uneven light) or sb
    max_tilt_deg: 60.0      # no pose beyond these
    min_square_px: 8.0
    max_rms_px: 1.0
    record_every: 10        # image_recorded (what the calibrator records): every 10th frame
/orthocal/planner:
  ros__parameters:
    mechanism: orthoglide    # orthoglide, delta, linear_delta or a mechanism file (read only)
    criterion: C3           # C1, C2, C3 or D
    num_poses: 18
    chains: [0, 1, 2]
    configuration: 1
    time_budget: 2.0        # wall seconds of the whole search (restarts, polish, tempering walks)
    restarts: 10
    seed: 0
    polish: true            # Fedorov-exchange polish of DETMAX's best set
    rounds: 0               # iterated-local-search rounds after the polish (0 = none)
    tempering_steps: 0      # parallel-tempering steps per walk (0 = until time_budget)
    tempering_walks: 2      # 0, 1 or 2 tempering walks, one process each (0 = no tempering)
    base_frame: base        # frame of planned_poses and next_pose (read only)
    certify: true           # the certified lower bound on the optimum C2/C3 and the set's gap to it
    bound_slices: 2         # slices of the bound (one SDP each): more is tighter and slower
    samples_per_pose: 10    # the calibrator's; used by C3 only with a systematic noise part
    noise_model_file: ""    # qualified camera noise model (qualify_noise output) for C3; "" = configuration's
    data_root: ""           # noise_model_file, next_pose_from must be inside it (read only); "" = working directory at start
    next_pose_from: ""      # next_pose: the samples so far (a result YAML or a run bag folder)
    next_pose_criterion: accuracy   # next_pose: accuracy (predicted workspace RMS) or C1, C2, C3, D
/orthocal/calibrator:
  ros__parameters:
    mechanism: orthoglide    # orthoglide, delta, linear_delta or a mechanism file (read only)
    configuration: 1
    chains: [0, 1, 2]
    samples_per_pose: 10
    settle_time: 0.2        # s
    settle_tolerance: 5.0e-5  # m per joint
    weighted_identification: false   # generalized least squares with the samples' camera covariances
    encoder_sigma: 1.0e-5   # m, 1 sigma of one joint reading, in those weights (/ sqrt(samples_per_pose) for a sample)
    move_timeout: 15.0      # s, then the pose is skipped
    topic_timeout: 3.0      # s without joint_states/board_pose ends the run with ERROR
    data_root: ""           # bag_dir, output_dir, noise_model_file, model_file must be inside it
                            # (relative to it; read only); "" = the working directory at start
    bag_dir: bags           # inside data_root
    output_dir: results     # inside data_root
    run_name: ""
    follow_targets: false
    tick_hz: 50.0
    qualify_count: 8        # qualify_noise: static poses spread over the workspace
    qualify_samples: 20     # qualify_noise: board_pose measurements per pose
    noise_model_file: ""    # qualify_noise output; "" = <output_dir>/noise_model.yaml
    record_images: true     # record image_raw/camera_info/camera_status when published
    base_frame: base        # frame of target / planned_poses
    camera_frame: camera    # board_pose in another frame is refused (set this to its frame)
    # joint_names: [x_axis, y_axis, z_axis]   # default: the mechanism's joints
    trajectory_topic: joint_trajectory_controller/joint_trajectory   # JointTrajectory command (read only)
    command_interface: topic   # topic (JointTrajectory) or action (FollowJointTrajectory goals) (read only)
    trajectory_action: joint_trajectory_controller/follow_joint_trajectory   # FollowJointTrajectory (read only)
    goal_tolerance: 0.0001  # m, action: each joint's goal position tolerance (0 = the controller's default)
    path_tolerance: 0.0     # m, action: each joint's path position tolerance (0 = the controller's default)
    goal_time_tolerance: 1.0   # s, action: after the trajectory's end (0 = the controller waits on)
    move_duration: 1.0      # s, time_from_start of each commanded pose
    model_file: ""          # the model in use: a calibration result YAML; history:last = robot_id's last done calibration; "" = a-priori model
    robot_id: robot         # each result also gets a row in data_root/orthocal.db under this name (read only); "" = no history
    validate_count: 10      # validate: held-out poses
    validate_seed: 0        # validate: seed of their draw
    run_mode: planned       # calibrate runs: planned (planner's poses), adaptive, monitor, watch
    target_accuracy: 0.0002 # m, adaptive: stop at this predicted 95 % workspace RMS error
    max_poses: 40           # adaptive: at most this many samples (then WARN)
    monitor_window: 10      # monitor, watch: samples per chi-square window
    monitor_alpha: 0.0001   # monitor, watch: false alarms per window
    monitor_poses: 0        # monitor: poses, watch: samples, before the session ends (0 = until cancel)
    monitor_seed: 0         # monitor: seed of the visited poses
    watch_move_threshold: 0.001   # m, watch: a new sample once a joint moved this far from the last
/orthocal/visualizer:       # the live markers (markers/*, MarkerArray, latched, in base_frame)
  ros__parameters:
    mechanism: orthoglide    # orthoglide, delta, linear_delta or a mechanism file (read only)
    configuration: 1        # the candidate workspace shown (as the planner's)
    base_frame: base        # frame of the markers (the calibrator's base_frame)
    markers: true           # false: clear every marker and publish none
    workspace_points: 500   # at most this many candidates on markers/workspace (every n-th)
    error_scale: 0.0        # error arrows drawn this many times their length; 0 = automatic
