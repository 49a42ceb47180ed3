# The small world of bundles/default.train.yaml under the reference rules (docs/environment.md, "Rules").
world:
  rules: reference
  n_uavs: 5
  map_size: 9
  n_buildings: 1
  max_small: 6
  max_big: 0
  episode_steps: 300
  box_spawn_height_u: 1.0
  spawn_xy_u: 2.0
  spawn_z_min_u: 1.5
  spawn_z_max_u: 3.0
