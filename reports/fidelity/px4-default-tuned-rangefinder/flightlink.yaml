link:
  command_timeout_wall_s: 5.0
  command_retries: 6
  heartbeat_timeout_wall_s: 60.0
  ready_timeout_s: 300.0
  takeoff_timeout_s: 120.0
  link_lost_wall_s: 15.0
safety:
  world_timeout_s: 20.0
