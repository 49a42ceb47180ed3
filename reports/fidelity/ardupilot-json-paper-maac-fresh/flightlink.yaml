link:
  link_lost_wall_s: 60.0
  heartbeat_timeout_wall_s: 60.0
