phone_bridge:
  ros__parameters:
    host: 0.0.0.0
    port: 8765
    token: ''
    max_message_bytes: 8388608
    tls_cert: ''
    tls_key: ''
    feedback_rate_hz: 10.0
    ping_interval_s: 0.1
    ping_timeout_s: 3.0
    max_frames_per_s: 120.0
    max_messages_per_s: 400.0
    pred_horizon: 16
    exec_horizon: 8
    action_dt: 0.1
