safety:
  min_separation_u: 0.5
  separation_lookahead_s: 0.25
  keepout_margin_u: 0.25
link:
  link_lost_wall_s: 15.0
