# flightlink fleet config: three vehicles on one machine against `sim-bridge world --n 3` (or
# `sim-bridge vehicles --n 3`).
# Shared settings at top level; per-vehicle overrides under `vehicles:`.
# Run one process per vehicle:
#   flightlink run --bundle bundles/default --vehicle 0 --fleet demo --config configs/fleet-example.yaml
fleet: demo
takeoff_alt_u: 3.0
origin_enu_u: [0.0, 0.0, 0.0]   # the simulated vehicles' LOCAL_NED origin is the world origin
link:
  autopilot: ardupilot
  telemetry_rate_hz: 20
  heartbeat_timeout_wall_s: 60  # started beside the simulator: give it time to open its ports
  # signing_key: keys/fleet.key  # MAVLink 2 signing (64 hex digits or a passphrase)
setpoints:
  mode: velocity                # velocity: type_mask 3527; position: 3576
  rate_wall_hz: 20
safety:
  fence_margin_u: 0.5
  min_separation_u: 1.0
  close_separation_u: 0.6       # big-box partner, or a peer mirroring our move
  reaction_s: 0.25              # stopping points: velocity kept this long, then braking at
  brake_accel_u_per_s2: 2.0     # this rate (the JSBSim vehicles ramp at 2.5 u/s²)
  max_speed_u_per_s: 1.5
  max_accel_u_per_s2: 4.0
  keepout_margin_u: 0.25
  peer_timeout_s: 1.5
  world_timeout_s: 5.0
  position_timeout_s: 2.0       # no LOCAL_POSITION_NED this long: hold with zero velocity
  stale_wall_s: 10.0            # any input this many wall seconds old is stale
  max_peer_speed_u_per_s: 10.0  # faster peer states are implausible: dropped
  world_margin_u: 5.0           # peers and world points must lie within the world box + this
  on_exit: hold
zenoh:
  mode: peer
  # Every process listens on its own endpoint and connects to the others (and to the world
  # server). On a real network, list the vehicles' addresses, or use mode: client and a router.
  connect: [tcp/127.0.0.1:7450, tcp/127.0.0.1:7451, tcp/127.0.0.1:7452, tcp/127.0.0.1:7447]
  # Loopback needs no authentication. Beyond loopback flightlink refuses to start without
  # transport authentication (mutual TLS or user-password) AND a fleet key (or --insecure);
  # see docs/flightlink.md, Deployment.
  # fleet_key: keys/fleet.key   # payload signing (HMAC-SHA256): 64 hex digits or a passphrase
  # replay_window_wall_s: 5.0   # payloads stamped further from our clock (UTC) are dropped
  # user: uav                   # user-password authentication
  # password_file: keys/zenoh.pw
  # password_dictionary_file: keys/zenoh.users   # on the listening side: user:password lines
  # tls_root_ca: keys/ca.pem    # mutual TLS (all three), with tls/HOST:PORT endpoints
  # tls_certificate: keys/uav.pem
  # tls_private_key: keys/uav.key
vehicles:
  0:
    link: {connect: "tcp:127.0.0.1:5760"}
    zenoh: {listen: [tcp/127.0.0.1:7450], connect: [tcp/127.0.0.1:7451, tcp/127.0.0.1:7452, tcp/127.0.0.1:7447]}
  1:
    link: {connect: "tcp:127.0.0.1:5770"}
    zenoh: {listen: [tcp/127.0.0.1:7451], connect: [tcp/127.0.0.1:7450, tcp/127.0.0.1:7452, tcp/127.0.0.1:7447]}
  2:
    link: {connect: "tcp:127.0.0.1:5780"}
    zenoh: {listen: [tcp/127.0.0.1:7452], connect: [tcp/127.0.0.1:7450, tcp/127.0.0.1:7451, tcp/127.0.0.1:7447]}
