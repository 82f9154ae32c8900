# Policy runner node parameters (docs/robot.md).
# Defaults equal PolicyRunnerConfig in nodes/policy_runner.py (test/test_parameters.py keeps
# them equal); nested keys are the dotted parameter names. Every parameter is read-only.
# The robot (URDF, frames, TCP offset, IK) comes from the validator's file (robot_params).
policy_runner:
  ros__parameters:
    # checkpoint file run at start-up; '' waits for /model/checkpoint
    checkpoint: ''
    # run only this model version; '' takes every new one from /model/checkpoint between chunks
    pin_version: ''
    # torch device: auto, cpu or cuda
    device: auto
    # torch intra-op threads (0 = torch default)
    torch_threads: 1
    # the validator's parameter file holding the robot description; '' = config/validator.yaml
    robot_params: ''
    # execute each chunk this many times slower than the policy plans it (a first run: 2 to 4); the limits are checked on the slowed chunk
    time_scale: 1.0
    # the joints, gripper and extras of an observation must be this close to its anchor (the image, or the joints without one) (s)
    sync_tolerance_s: 0.05
    # after a refused chunk, query the same observation again after this (s)
    retry_s: 0.5
    # how often a running chunk is checked (s)
    watchdog_period_s: 0.02
    # DiagnosticArray of every decision
    diagnostics_topic: /policy_runner/diagnostics
    # the sent plan: <topic>/path (nav_msgs/Path), <topic>/markers (MarkerArray)
    plan_topic: /policy_runner/plan
    topics:
      # arm command: trajectory_msgs/JointTrajectory
      command: /joint_trajectory_controller/joint_trajectory
      # gripper command: trajectory_msgs/JointTrajectory of the gripper joint
      gripper_command: /gripper_controller/joint_trajectory
      # sensor_msgs/JointState of the arm joints
      joint_states: /joint_states
      # sensor_msgs/JointState holding the gripper joint
      gripper_state: /joint_states
      # wrist camera: sensor_msgs/CompressedImage (JPEG)
      image: /wrist/camera/image/compressed
      # wrist camera: sensor_msgs/CameraInfo (latched)
      camera_info: /wrist/camera/camera_info
      # extras stream <name> of a policy is on <extras_prefix><name> (stamped JointState)
      extras_prefix: /wrist/extras/
      # std_msgs/Bool deadman: true to move
      enable: /policy_runner/enable
    gripper:
      # gripper joint in the gripper state and command
      joint: gripper_width
      # joint position when fully open
      open_position: 0.085
      # joint position when closed
      closed_position: 0.0
      # opening width (m) when fully open
      stroke: 0.085
    safety:
      # the enable (std_msgs/Bool true) must be newer than this (s), or the arm holds
      enable_timeout_s: 0.5
      # hold when the newest camera image is older than this (s; policies with an image)
      max_camera_age_s: 0.25
      # hold when the newest joint state is older than this (s)
      max_joint_age_s: 0.25
      # refuse a waypoint closer than this to a URDF joint limit (rad or m)
      joint_limit_margin: 0.05
      # fraction of the URDF joint velocity limits a chunk may use
      velocity_scale: 1.0
      # refuse a chunk whose IK solution moves a joint more than this between two waypoints (rad; an IK branch jump)
      max_joint_step: 0.35
      # refuse a chunk whose TCP moves faster than this (m/s)
      max_tcp_speed: 1.0
      # refuse a waypoint whose Jacobian condition number reaches this
      singularity_error: 30.0
      # refuse a waypoint whose IK position residual is above this (m)
      position_tolerance: 0.002
      # refuse a waypoint whose IK rotation residual is above this (rad)
      rotation_tolerance: 0.02
      # DLS iterations per waypoint, warm-started from the previous one
      ik_iterations: 50
      workspace:
        # box or sphere
        shape: box
        # box: lowest corner [x, y, z] (m)
        box_min: [0.05, -0.55, -0.01]
        # box: highest corner [x, y, z] (m)
        box_max: [1.1, 0.55, 0.6]
        # sphere: centre [x, y, z] (m)
        center: [0.0, 0.0, 0.365]
        # sphere: radius (m)
        radius: 0.89
