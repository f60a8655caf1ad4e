# Default parameters of the orthocal nodes (standard ros__parameters layout, namespace /orthocal).
#   orthocal bringup --params config/orthocal.yaml          (all nodes, one process)
#   orthocal run calibrator --ros-args --params-file config/orthocal.yaml
# Units SI (m, rad, s). Keep `configuration` and `chains` equal across nodes.
/orthocal/encoder_sim:
  ros__parameters:
    seed: 0                 # true geometry + encoder noise
    perturbation: 1.0       # x (2 mm on L and MB', 1 deg on psi/theta), 1 sigma per parameter
    rate_hz: 100.0          # joint_states and sim/true_pose
    max_speed: 0.1          # m/s, peak Cartesian speed of a move
    encoder_sigma: 1.0e-5   # m
/orthocal/camera_sim:
  ros__parameters:
    configuration: 1        # 1: cube, sigma_xy 0.13-0.23 mm; 2: singularity-bounded, 5x slope
    rate_hz: 30.0           # board_pose
    seed: 0
    orientation_sigma: 0.000872664626   # rad (0.05 deg)
/orthocal/planner:
  ros__parameters:
    criterion: C3           # C1, C2, C3 or D
    num_poses: 18
    chains: [0, 1, 2]
    configuration: 1
    restarts: 10
    seed: 0
    polish: true            # Fedorov-exchange polish of DETMAX's best set
/orthocal/calibrator:
  ros__parameters:
    configuration: 1
    chains: [0, 1, 2]
    samples_per_pose: 10
    settle_time: 0.2        # s
    settle_tolerance: 5.0e-5  # m per joint
    move_timeout: 15.0      # s, then the pose is skipped
    topic_timeout: 3.0      # s without joint_states/board_pose ends the run with ERROR
    bag_dir: bags
    output_dir: results
    run_name: ""
    follow_targets: false
    tick_hz: 50.0
