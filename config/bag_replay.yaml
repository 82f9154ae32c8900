# bag_replay: plays recorded episodes back onto the device topics (docs/dataset.md).
# Defaults equal BagReplayConfig in nodes/bag_replay.py (test/test_parameters.py keeps them
# equal); nested keys are the dotted parameter names. (live): applied while running
# (ros2 param set); every other parameter is read-only.
bag_replay:
  ros__parameters:
    # An episode bag, a data root, or a directory of episode bags
    path: ''
    # Playback speed factor (2.0 plays twice as fast)
    rate: 1.0
    # Start again from the first episode after the last (set to false while looping: stop after the last episode)
    loop: false
    # Skip this much of the start of every episode (s)
    start_offset_s: 0.0
    # Rewrite message stamps so the recording happens now
    remap_stamps: true
    # Publish under this device name instead of the recorded one ('' = as recorded)
    device: ''
    # Per-device topics not played (a trailing / excludes every topic under it)
    exclude: [episode, validity, robot/joint_states, foresight/]
    # Wait this long after start-up before the first message, so that subscribers can connect (s)
    delay_s: 0.5
    # Before playing, wait until every stream topic played has this many subscribers matched (0: do not wait; the subscribers of offline PI: the inference node and a dataset writer are 2)
    wait_for_subscribers: 0
    # Give up waiting for subscribers after this long and play anyway, naming the topics short of them (s)
    wait_timeout_s: 30.0
    # After the last message, wait up to this long for every matched subscriber to acknowledge what was published (reliable topics) before the summary and exit (s)
    ack_timeout_s: 5.0
    # Shut down after the last message (when not looping)
    exit_when_done: true
