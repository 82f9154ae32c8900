# Validator node parameters (docs/validator.md). Defaults equal ValidatorConfig in
# nodes/validator.py; test/test_validator_node.py keeps them equal.
validator:
  ros__parameters:
    # check only these devices; empty: every device that publishes /<device>/tcp_pose
    devices: []
    # how often to look for new devices (s)
    discovery_period_s: 1.0
    # frames waiting for the worker, all devices together; beyond it a frame gets a validator_overloaded verdict without checks
    queue_size: 480
    # robot description; empty: config/rizon4_robotiq.urdf
    urdf_path: ''
    # URDF frame of the robot base (fixed to the root)
    base_frame: 'base_link'
    # URDF frame of the tool centre point
    tip_frame: 'tcp'
    # extra TCP pose in tip_frame, [x, y, z, qx, qy, qz, qw] (e.g. a longer adapter)
    tip_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # joints a cold IK solve starts from (rad); empty: zeros
    seed_joints: [0.0, -0.69813, 0.0, 1.570796, 0.0, 0.69813, 0.0]
    # robot base pose in world [x, y, z, qx, qy, qz, qw] until the phone sends robot_base
    robot_base: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # feature count below which tracking is flagged
    min_features: 30
    # feature count that clears a low-feature flag
    features_clear: 45
    # distance from the constant-velocity prediction that is a jump (m)
    max_position_jump_m: 0.02
    # acceleration between adjacent frames that is a spike (m/s²)
    max_acceleration: 15.0
    # TCP speed limit (m/s)
    max_speed: 2.5
    # TCP angular speed limit (rad/s)
    max_angular_speed: 8.0
    # change of angular velocity between adjacent frames that is a jump (rad/s)
    max_angular_velocity_jump: 10.0
    # a speed flag clears below this fraction of the limit
    speed_clear_ratio: 0.8
    # stamp gap that counts as dropped frames (s)
    max_frame_gap_s: 0.1
    # consecutive bad frames before low features or a speed limit is flagged
    enter_frames: 2
    # frames still flagged after ARKit tracking is normal again
    tracking_hold_frames: 3
    # centre of the reach sphere in the base frame (m)
    workspace_center: [0.0, 0.0, 0.365]
    # reach sphere radius (m) for workspace_frame; 0 disables
    workspace_radius: 0.89
    # frame whose origin must lie in the reach sphere
    workspace_frame: 'flange'
    # IK position residual above which a pose is unreachable (m)
    unreachable_position_m: 0.005
    # IK rotation residual above which a pose is unreachable (rad)
    unreachable_rotation_rad: 0.035
    # distance to a joint limit that is flagged (rad or m)
    joint_limit_margin: 0.1
    # Jacobian condition number that warns (near_singularity)
    singularity_warn: 17.0
    # Jacobian condition number that invalidates (singularity)
    singularity_error: 30.0
    # length (m) scaling the rotation rows of the Jacobian and of the IK error
    characteristic_length: 0.4
    # fraction of the URDF joint velocity limits that consecutive solutions may use
    velocity_scale: 1.0
    # joint velocities are not checked across a longer stamp gap (s)
    max_velocity_dt_s: 0.2
    # DLS iterations per warm-started frame
    ik_max_iterations: 10
    # DLS iterations from the seed (first frame, or retry)
    ik_cold_iterations: 100
    # while a pose stays unreachable, retry from the seed every this many frames
    ik_cold_retry_every: 10
    # DLS damping λ (m)
    ik_damping: 0.001
    # gripper stroke (m); wider is flagged
    gripper_max_width: 0.085
