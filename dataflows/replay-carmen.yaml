# Real data: the ACES building log (Radish; 180 beams over 180°, corrected poses) replayed
# through the mapper, as fast as the mapper answers (lockstep on the mapper's pose).
#
#   cargo run --release -- run dataflows/replay-carmen.yaml
#
# Leaves out/replay/aces-map.pgm + .yaml and aces-estimate.tum; ends when the log
# is over.
namespace: replay
nodes:
  - id: replay
    node: carmen-replay
    params:
      log: ../data/carmen/aces-corrected.log.gz
      speed: 0            # 0: each scan waits for the mapper's pose; 1: recorded speed
    inputs:
      pose: mapper/pose
  - id: mapper
    node: grid-mapper
    params:
      laser_pose: [0.0, 0.0, 0.0]   # CARMEN logs give the laser's pose
      max_range_m: 20.0             # the SICK's long returns graze walls; gmapping's maxUrange
      initial_size_m: 40.0
      update_min_m: 0.0
      update_min_rad: 0.0
      save_path: ../out/replay/aces-map
      trajectory_path: ../out/replay/aces-estimate.tum
      summary_path: ../out/replay/aces-mapper-summary.json
    inputs:
      scan: replay/scan
      odom: replay/odom
