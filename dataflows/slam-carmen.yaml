# SLAM that closes its loops, on a real log with bad wheels: the ACES building (Radish), its
# corrected poses the reference, its odometry replaced by a drifting one (3 % / 3 % / 0.01 rad
# per m, seed 3: the SLAM issue's model), mapped by the grid-mapper with `loop_closure: true`.
# The replay waits for the mapper's answer to each scan (speed 0), so the run is the same on
# any machine. Score it with evo:
#   evo_ape tum out/slam/reference.tum out/slam/estimate.tum --align
#   evo_rpe tum out/slam/reference.tum out/slam/estimate.tum --delta 1 --delta_unit m
# Watch the map and the pose graph (closures green, switched off red) in Rerun:
#   cargo run --release -- run dataflows/slam-carmen.yaml --rerun save:out/slam/slam.rrd
#   rerun out/slam/slam.rrd
namespace: slam
nodes:
  - id: replay
    node: carmen-replay
    params:
      log: ../data/carmen/aces-corrected.log.gz
      speed: 0
      odometry_noise: { translation: 0.03, rotation: 0.03, heading_bias_per_m: 0.01, seed: 3 }
      reference_path: ../out/slam/reference.tum
      summary_path: ../out/slam/replay-summary.json
    inputs:
      pose: mapper/pose
  - id: mapper
    node: grid-mapper
    params:
      laser_pose: [0.0, 0.0, 0.0]   # CARMEN logs give the laser's pose
      max_range_m: 20.0
      initial_size_m: 40.0
      update_min_m: 0.0
      update_min_rad: 0.0
      line_cells: 2                 # 5 × 5 blocks for the wall lines: the SICK's 1° beams at
                                    # metres leave a wall's hits 5-10 cm apart
      loop_closure: true
      back_end:
        node_min_m: 0.0             # the log's scans are ~1 m apart: each is a node
        node_min_rad: 0.0
        # Odometry edges beside the front end's, σ as the wheels' (here the injected drift's:
        # 3 % of each step's travel and turn, 0.01 rad of heading per metre).
        odometry_sigma_per_m: 0.03
        odometry_sigma_per_rad: 0.03
        odometry_sigma_rad_per_m: 0.01
      save_path: ../out/slam/map
      trajectory_path: ../out/slam/estimate.tum
      summary_path: ../out/slam/mapper-summary.json
    inputs:
      scan: replay/scan
      odom: replay/odom
