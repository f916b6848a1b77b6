# The default beamflow dataflow: both systems of the report, unattended; it stops by itself.
#
#   cargo run --release -- run dataflow.yaml
#
# Tumour tracking (dataflows/tracking.yaml): breathing target, 115 ms imaging latency, the
# report's 6-DOF arm, 1 kHz loop over Zenoh in lockstep. Mapping (dataflows/mapping.yaml): a
# TurtleBot3 Burger with an LDS-01 explores a small house with drifting odometry and maps it.
# The arm tracks for 150 s of simulated time; the base explores until the map is complete
# (~130 s); the run ends when both are over. It writes out/evaluation.json (beam-to-target error
# and limits, scored from the streams), out/tracking-summary.json (the tracker's own), out/plant-summary.json (real-time factor, per-tick latency), and out/mapping/ (the
# map as map_server files, TUM trajectories, summaries) and out/beamflow.rrd (every stream,
# for `rerun out/beamflow.rrd`); see README.md and ARCHITECTURE.md.
namespace: demo
duration: 150s
nodes:
  - id: plant
    node: arm-plant
    cpu_affinity: [0]            # plant and PID (the critical path) share a CPU: README, "Tumour tracking"
    params:
      model: &model models/lbr-iiwa-report.yaml   # or models/lbr-iiwa7.yaml (the 7-DOF iiwa 7)
      time: lockstep
      summary_path: out/plant-summary.json
    inputs:
      effort: { from: pid/effort, max_age: 20ms }   # no valid effort for 20 ms: the arm brakes
  - id: pid
    node: joint-pid
    cpu_affinity: [0]
    params:
      model: *model
      omega_rad_s: 100           # gains tuned from the model (nodes/joint-pid/README.md)
      integral_zero_rad_s: 2
    inputs:
      state: plant/state
      setpoint: tracker/setpoint
  - id: tracker
    node: ik-tracker
    cpu_affinity: [1]
    params:
      model: *model
      position_gain: 30
      orientation_gain: 30
      sad_m: 0.8
      score_after_s: 2.0
      summary_path: out/tracking-summary.json
    inputs:
      state: plant/state
      target: target/observed
      truth: target/truth
  - id: evaluator                # scores the arm from the streams (nodes/evaluator)
    node: evaluator
    cpu_affinity: [1]
    params:
      model: *model
      sad_m: 0.8
      score_after_s: 2.0
      summary_path: out/evaluation.json
    inputs:
      state: plant/state
      truth: target/truth
      effort: pid/effort
      setpoint: tracker/setpoint
      status: tracker/status
  - id: target
    node: target-motion
    cpu_affinity: [1]
    params:
      rate_hz: 100
      motion:
        mode: breathing
        center_m: [1.0986374, 0.0, -0.0436597]
        direction: [0.0, 1.0, 0.0]
        amplitude_m: 0.02
        period_s: 4.0
        n: 2
      observed: { latency_s: 0.115, rate_hz: 26, noise_m: 0.0001, seed: 1 }
    inputs:
      clock: plant/state
  # --- the Rerun mirror: every stream into out/beamflow.rrd (`beamflow run ... --rerun MODE`
  # sends it to a viewer instead: connect[:ADDR], spawn; or off) ---
  - id: rerun
    node: rerun-mirror
    params:
      sink: { save: out/beamflow.rrd }
      model: *model
      world: worlds/house.yaml
      odom_start: [0.7, 3.1, 0.0]
      draw_hz: 20                 # per stream, in simulated time; every sample is still counted
      summary_path: out/mirror-summary.json
  # --- mapping: TurtleBot3 Burger in the house (dataflows/mapping.yaml) ---
  - id: base
    node: base-plant
    params:
      world: &world worlds/house.yaml
      time: lockstep
      dt_s: 0.02
      # Wheel slip: 2 % per-tick noise on each wheel and a ±1 % radius mismatch, so the raw
      # odometry drifts like a real base's (metres of error over a run); the mapper corrects it.
      odom_noise: { sigma: 0.02, left_bias: 0.01, right_bias: -0.01 }
      seed: 7
      trajectory_path: out/mapping/truth.tum
      odom_trajectory_path: out/mapping/odom.tum
      trajectory_period_s: 0.02     # every tick: each mapper pose has its true pose
      summary_path: out/mapping/base-summary.json
    inputs:
      cmd_vel: explorer/cmd_vel
  - id: lidar
    node: lidar-sim
    params:
      world: *world
      seed: 8
    inputs:
      pose: base/truth
  - id: mapper
    node: grid-mapper
    params:
      initial_pose: &start [0.7, 3.1, 0.0]   # the world's start: the map frame is the world's
      save_path: out/mapping/map
      trajectory_path: out/mapping/estimate.tum
      summary_path: out/mapping/mapper-summary.json
    inputs:
      scan: lidar/scan
      odom: base/odom
  - id: explorer
    node: explorer
    params:
      initial_pose: *start
      summary_path: out/mapping/explorer-summary.json
    inputs:
      odom: base/odom
      pose: mapper/pose
      map: mapper/map
      scan: lidar/scan
