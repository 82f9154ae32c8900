# Simulated arm node parameters (docs/robot.md, sim_robot).
# Defaults equal SimRobotConfig in nodes/sim_robot.py (test/test_parameters.py keeps them
# equal); nested keys are the dotted parameter names. Every parameter is read-only.
# The robot (URDF, frames, TCP offset, seed joints) comes from the validator's file.
sim_robot:
  ros__parameters:
    # the validator's parameter file holding the robot description; '' = config/validator.yaml
    robot_params: ''
    # realtime (wall clock) or lockstep (own /clock, see docs/robot.md)
    mode: realtime
    # lockstep: wall seconds without a trajectory before the arm holds one step
    idle_advance_s: 0.5
    # layout seed of the first episode (then +1, ...)
    first_seed: 1000000
    # episodes to run, then stop; 0: keep going
    episodes: 0
    # control steps (10 Hz) before an episode is cut off
    max_steps: 400
    # layout preset: easy, normal or hard
    difficulty: normal
    # write the scores here (JSON) after the last episode
    results_path: ''
    # render and publish the wrist camera
    publish_images: true
    # SIMULATION ONLY extras streams published each step on <extras_prefix><name>: sim_state, perceived_state, object_map, map_relations
    extras: [sim_state]
    # JPEG quality of the camera images
    jpeg_quality: 85
    # act as the operator holding the enable: publish true on topics.enable while episodes run
    hold_enable: false
    # std_msgs/String JSON score of each finished episode
    episode_topic: /sim_robot/episode
    # lockstep: the policy runner's diagnostics topic; a refused chunk or a hold there makes the arm hold a step at once instead of after idle_advance_s ('' = off)
    runner_diagnostics: ''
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
