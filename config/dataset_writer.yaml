# dataset_writer: one rosbag2 (MCAP) per episode under data_root (docs/dataset.md).
dataset_writer:
  ros__parameters:
    data_root: ~/robopocket_data
    discovery_period_s: 0.5
    preroll_s: 1.0
    stop_grace_s: 0.3
    flush_period_s: 1.0
    replay_dt: 0.1
    max_episode_s: 1800.0
    min_free_mb: 1000
    max_queue: 20000
