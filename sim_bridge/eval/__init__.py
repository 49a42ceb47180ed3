"""SITL-in-the-loop evaluation: ``sim-bridge eval`` flies a policy bundle on simulated airframes.

One command runs the whole deployment chain and the kinematic evaluation of the same bundle on
the same seeds, and puts them side by side:

    world server + N vehicles  <-- MAVLink (TCP) -->  N x ``flightlink run`` processes
                (this process)  <----- Zenoh ----->   (one per vehicle, own process group)

- **Vehicles** (:mod:`.sources`): ``--airframe jsbsim`` runs the bridge's JSBSim quadrotors in
  this process (:class:`sim_bridge.vehicles.Fleet`, each behind its own MAVLink TCP port);
  ``ardupilot``, ``ardupilot-json`` (ArduPilot flying our JSBSim airframe over the JSON backend)
  and ``px4`` launch real SITL instances (:mod:`sim_bridge.sitl`) when their binaries are present.
- **World server**: :class:`sim_bridge.world_server.WorldServer` runs the uavlds rules on the
  vehicles' true positions and publishes the world over Zenoh; its episodes are seeded as
  ``uavlds eval``'s (``episode_seeds``), so both sides meet the same worlds.
- **flightlink**: one ``flightlink run`` per vehicle, started as a process with only MAVLink
  and Zenoh between it and the rest (this package never imports flightlink or torch).

The kinematic side is :func:`uavlds.evaluation.evaluate` of the bundle (ONNX Runtime, via the
torch-free bundle loader of ``policy_export``). Written under ``--out``: ``table.txt`` (both
metric tables side by side plus flightlink's safety interventions), ``metrics.json``
(summaries, per-episode values, process events), ``top_view.png`` and ``trajectory_3d.png``
(episode 0, simulated tracks solid, kinematic tracks dashed), ``tracks.npz`` and ``logs/``
(each flightlink's decision log, MAVLink tlog and console output).

Robustness: every wait has a deadline (start-up, staging, each episode, the whole run); a
process that dies is reported with the tail of its output and ends the run (exit code 1,
finished episodes are still written); SIGINT/SIGTERM end it cleanly (exit 130); every process
started here is stopped (SIGTERM to its process group, then SIGKILL), also on exceptions and
at interpreter exit.

Modules, one responsibility each:

- :mod:`.command`: the options, the world to fly (:func:`bundle_world`), the run and its outputs;
- :mod:`.harness`: :class:`HarnessRun`, the flight itself (episodes, pacing, deadlines, tracks);
- :mod:`.sources`: where the vehicles are (JSBSim fleet or SITL instances, clock, true state);
- :mod:`.study`: the finished episodes on disk, written as each ends (``--resume`` continues
  from them, ``--stop-after`` ends a part);
- :mod:`.children`: the processes and ports the harness owns, :class:`EvalError`;
- :mod:`.metrics`: safety interventions, decision timing and tracking from the decision logs;
- :mod:`.figures`: the top view and 3-D view of episode 0.
"""

from sim_bridge.eval.children import EvalError, free_port, free_port_block
from sim_bridge.eval.command import bundle_world, register, run_eval
from sim_bridge.eval.harness import (
    SITL_STARTUP_TIMEOUT_S,
    STARTUP_TIMEOUT_WALL_S,
    HarnessRun,
    write_flightlink_config,
)
from sim_bridge.eval.metrics import decision_stats, interventions, interventions_table

__all__ = [
    "SITL_STARTUP_TIMEOUT_S",
    "STARTUP_TIMEOUT_WALL_S",
    "EvalError",
    "HarnessRun",
    "bundle_world",
    "decision_stats",
    "free_port",
    "free_port_block",
    "interventions",
    "interventions_table",
    "register",
    "run_eval",
    "write_flightlink_config",
]
