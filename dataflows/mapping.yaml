# Mapping, TurtleBot3 style: a Burger with an LDS-01 lidar explores a small house unattended and
# builds an occupancy-grid map, as the report did with gmapping, teleop and map_saver.
#
#   cargo run --release -- run dataflows/mapping.yaml
#
# The base is the clock (lockstep: every tick waits for the explorer's answer, so the run does
# not depend on machine load). The run ends when the explorer finds no reachable frontier (or
# after `duration` of simulated time). It leaves in out/mapping/:
#   map.pgm + map.yaml            the map, map_server format (also saved on a Zenoh query on
#                                 mapping/mapper/save)
#   truth.tum, odom.tum, estimate.tum   the true, odometry and mapper trajectories (TUM: evo)
#   base-summary.json, mapper-summary.json, explorer-summary.json
# Change `world` to ../worlds/arena.yaml for the TurtleBot3-world-like arena.
namespace: mapping
duration: 900s
nodes:
  - id: base
    node: base-plant
    params:
      world: &world ../worlds/house.yaml
      time: lockstep
      dt_s: 0.02
      # Wheel slip: 2 % per-tick noise on each wheel and a ±1 % radius mismatch, so the raw
      # odometry drifts like a real base's (metres of error over a run); the mapper corrects it.
      odom_noise: { sigma: 0.02, left_bias: 0.01, right_bias: -0.01 }
      seed: 7
      trajectory_path: ../out/mapping/truth.tum
      odom_trajectory_path: ../out/mapping/odom.tum
      trajectory_period_s: 0.02     # every tick: each mapper pose has its true pose
      summary_path: ../out/mapping/base-summary.json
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
      save_path: ../out/mapping/map
      trajectory_path: ../out/mapping/estimate.tum
      summary_path: ../out/mapping/mapper-summary.json
    inputs:
      scan: lidar/scan
      odom: base/odom
  - id: explorer
    node: explorer
    params:
      initial_pose: *start
      summary_path: ../out/mapping/explorer-summary.json
    inputs:
      odom: base/odom
      pose: mapper/pose
      map: mapper/map
      scan: lidar/scan
