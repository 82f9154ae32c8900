# dataset_writer: one rosbag2 (MCAP) per episode under data_root (docs/dataset.md).
# Defaults equal DatasetWriterConfig in nodes/dataset_writer.py (test/test_parameters.py keeps them
# equal); nested keys are the dotted parameter names. (live): applied while running
# (ros2 param set); every other parameter is read-only.
dataset_writer:
  ros__parameters:
    # Dataset directory: episodes/, index.jsonl, quarantine/ (created if missing)
    data_root: ~/robopocket_data
    # How often the graph is searched for new device topics (s)
    discovery_period_s: 0.5
    # How long messages are kept back in case a start event published before them arrives after them (s)
    preroll_s: 1.0
    # After a stop, how long the episode stays open for messages published before it and late verdicts (s)
    stop_grace_s: 0.3
    # Recorded data is handed to the OS at least this often: what a crash of the writer can lose (s)
    flush_period_s: 1.0
    # Period of the replay trajectory sent to the phone after a save (s)
    replay_dt: 0.1
    # An episode with no stop after this long is saved incomplete (s)
    max_episode_s: 1800.0
    # Starts are refused below this much free disk; a recording is saved incomplete below half of it (MB)
    min_free_mb: 1000
    # Messages of one device waiting for the disk thread before new ones are dropped (the episode is saved incomplete)
    max_queue: 20000
    # Bytes of all devices waiting for the disk thread before the largest queue loses its oldest message (MB)
    max_queue_mb: 1024
    # Device topics subscribed at most; a new device is refused unless all its standard topics fit
    max_topics: 1024
    # extras/ and foresight/ topics subscribed per device beyond the standard names
    max_extras: 32
    # A device with no message and no open episode for this long keeps only its tcp_pose subscription (s)
    idle_device_s: 300.0
    # How often the data root's size and free disk are published on /dataset/status (s)
    status_period_s: 5.0
    serve:
      # interface to serve finished episodes on over HTTP, for trainers on other hosts ('': off; 0.0.0.0: every interface)
      host: ''
      # TCP port of the episode server (0: any free port)
      port: 8766
      # the address other hosts reach this one at, for the URL the announcements carry ('': host)
      advertise: ''
      # file holding the token every request must carry (Bearer); '': anyone who reaches the port reads every episode
      token_file: ''
      # certificate for https (robopocket cert); '': plain http
      tls_cert: ''
      # private key of tls_cert
      tls_key: ''
