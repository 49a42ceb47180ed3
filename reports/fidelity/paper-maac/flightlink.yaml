link:
  link_lost_wall_s: 15.0
