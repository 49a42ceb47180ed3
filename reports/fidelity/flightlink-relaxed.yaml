# flightlink safety settings closer to the kinematic world's contact rules (the fidelity
# study's "relaxed" runs): UAV contact is at 0.4 u (2 x uav_radius_u), building contact at
# 0.2 u (uav_radius_u). The defaults (1.0 u separation with 0.5 s look-ahead, 0.5 u keep-out)
# block the moves the policy needs next to a peer or a building.
safety:
  min_separation_u: 0.5
  separation_lookahead_s: 0.25
  keepout_margin_u: 0.25
