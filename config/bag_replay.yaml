# bag_replay: plays recorded episodes back onto the device topics (docs/dataset.md).
bag_replay:
  ros__parameters:
    path: ''
    rate: 1.0
    loop: false
    start_offset_s: 0.0
    remap_stamps: true
    device: ''
    exclude: [episode, validity, robot/joint_states, foresight/]
    delay_s: 0.5
    exit_when_done: true
