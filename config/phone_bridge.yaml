# Phone bridge parameters (docs/phone-protocol.md).
# Defaults equal PhoneBridgeConfig in nodes/phone_bridge.py (test/test_parameters.py keeps them
# equal); nested keys are the dotted parameter names. (live): applied while running
# (ros2 param set); every other parameter is read-only.
phone_bridge:
  ros__parameters:
    bridge:
      # pairing token phones must send in hello; '' makes the server generate a random one (there is no unauthenticated mode)
      token: ''
      # per-device credentials file (robopocket pair --device NAME --credentials FILE): a device in it needs its own token, reloaded on change; '': the pairing token only
      credentials: ''
      # interface to listen on (0.0.0.0: every interface, for phones on the lab Wi-Fi; 127.0.0.1: this machine only)
      host: 0.0.0.0
      # TCP port of ws://HOST:PORT/v1 (0: any free port)
      port: 8765
      # largest message accepted (bigger: close 1009)
      max_message_bytes: 8388608
      # PEM certificate file: serve wss:// (with tls_key)
      tls_cert: ''
      # PEM private key file of tls_cert
      tls_key: ''
      # seconds between clock pings (every 0.02 s for the first 2 s of a session)
      ping_interval_s: 0.1
      # close a session (4010) whose phone answered no ping for this long
      ping_timeout_s: 3.0
      # frames per second a session may send (more: rate_limited)
      max_frames_per_s: 120.0
      # messages of any type per second a session may send (more: rate_limited)
      max_messages_per_s: 400.0
      # most validator feedbacks per second per phone (a change of valid goes at once) (live)
      feedback_rate_hz: 10.0
      # foresight waypoints per query (sent in welcome)
      pred_horizon: 16
      # waypoints executed per query (sent in welcome)
      exec_horizon: 8
      # seconds between foresight waypoints (sent in welcome)
      action_dt: 0.1
      # close a connection that sent no hello for this long (s)
      hello_timeout_s: 5.0
      # device names with a live session or recent state (topics) at a time; a hello for another name is closed 4012
      max_devices: 32
      # serve only these device names ([] = any name); another name is closed 4011
      devices: []
      # destroy a device's topics once it has had no session for this long (s)
      idle_device_s: 300.0
      # serve the web phone (GET /) and the fleet dashboard (GET /dashboard, WebSocket /dashboard/v1) on this host and port; false: plain HTTP requests get 404
      web: true
      # a start that no dataset writer acknowledges within this long (s) while none hears the device is given up: error not_ready
      start_ack_timeout_s: 2.0
      # how long (s) a start waits for a dataset writer that hears the device but is slow to acknowledge (the take stays open) before it is given up: error not_ready
      start_ack_patience_s: 30.0
