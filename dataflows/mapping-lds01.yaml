# Mapping as dataflows/mapping.yaml, with the lidar node swapped for the real device's driver:
# `lidar` is lds01-driver reading the LDS-01's byte stream from a serial port, and `device`
# emulates that LDS-01 on a pseudo-terminal from lidar-sim's model (the same world, the same
# seeded noise). Nothing else changes: the mapper and the explorer read `lidar/scan` as before.
#
#   cargo run --release -- run dataflows/mapping-lds01.yaml
#
# On the robot, delete `device`, point the driver's `port` at the LDS-01 (/dev/ttyUSB0 on a
# TurtleBot3, 230400 baud) and run the base in realtime (`time: realtime`, `speed: 1`). Here the
# base runs in lockstep with the explorer, as in mapping.yaml, but nothing makes it wait for a
# scan through the terminal: on a loaded machine (two CPU burners beside it on 2 cores) it
# outran the driver and the explorer did not finish; realtime × 4 fared no better there (the
# mapper lost its pose). Unloaded, both meet the mapping bar. It leaves in
# out/mapping-lds01/ what mapping.yaml leaves in out/mapping/, plus lidar-summary.json (bytes,
# packets, what was thrown away) and device-summary.json.
namespace: mapping-lds01
duration: 900s
nodes:
  - id: base
    node: base-plant
    params:
      world: &world ../worlds/house.yaml
      time: lockstep                # as mapping.yaml: see the note above
      dt_s: 0.02
      odom_noise: { sigma: 0.02, left_bias: 0.01, right_bias: -0.01 }
      seed: 7
      trajectory_path: ../out/mapping-lds01/truth.tum
      odom_trajectory_path: ../out/mapping-lds01/odom.tum
      trajectory_period_s: 0.02
      summary_path: ../out/mapping-lds01/base-summary.json
    inputs:
      cmd_vel: explorer/cmd_vel
  - id: device                      # the LDS-01, emulated on a pseudo-terminal
    node: lds01-emulator
    params:
      world: *world
      seed: 8
      link: ../out/mapping-lds01/lds01.tty
      summary_path: ../out/mapping-lds01/device-summary.json
    inputs:
      pose: base/truth
  - id: lidar                       # the driver, as on the robot
    node: lds01-driver
    restart: on-failure             # a device that vanishes is opened again
    params:
      port: ../out/mapping-lds01/lds01.tty
      summary_path: ../out/mapping-lds01/lidar-summary.json
    inputs:
      clock: base/truth             # scans are stamped in the base's time
  - id: mapper
    node: grid-mapper
    params:
      initial_pose: &start [0.7, 3.1, 0.0]
      save_path: ../out/mapping-lds01/map
      trajectory_path: ../out/mapping-lds01/estimate.tum
      summary_path: ../out/mapping-lds01/mapper-summary.json
    inputs:
      scan: lidar/scan
      odom: base/odom
  - id: explorer
    node: explorer
    params:
      initial_pose: *start
      summary_path: ../out/mapping-lds01/explorer-summary.json
    inputs:
      odom: base/odom
      pose: mapper/pose
      map: mapper/map
      scan: lidar/scan
