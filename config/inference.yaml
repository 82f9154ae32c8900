# Inference node parameters (docs/policy.md). Defaults equal InferenceConfig in
# nodes/inference.py; test/test_parameters.py keeps them equal.
inference:
  ros__parameters:
    # checkpoint file served at start-up; '' waits for the trainer on /model/checkpoint
    checkpoint: ''
    # torch device: auto (CUDA if available), cpu or cuda
    device: 'auto'
    # end of the execution horizon: time, pose or either (whichever comes first)
    query_policy: 'either'
    # pose rule: TCP within this distance (m) of the exec_horizon-th waypoint
    reach_distance_m: 0.02
    # also serve foresight while no episode is recording (a device's first frame fires)
    query_outside_episodes: true
    # most queries in one forward pass
    max_batch: 8
    # seconds between looks for new devices
    discovery_period_s: 0.5
    # serve only these devices ([] = every device that appears)
    devices: []
    # publish camera/foresight_overlay (image with the foresight drawn in)
    publish_overlay: false
    # overlay only: TCP pose in the ARKit camera frame [x, y, z, qx, qy, qz, qw] (hello tcp_in_camera)
    tcp_in_camera: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # torch intra-op threads (0 = torch default); 1: on a CPU shared with other nodes,
    # more threads made queries slower (docs/policy.md)
    torch_threads: 1
