# Driving by hand while the map grows, as the report did with turtlebot3_teleop_key and
# gmapping on the real TurtleBot3:
#
#   cargo run --release -- run dataflows/teleop.yaml
#
# teleop gets the keyboard (its kind asks for the terminal): w/x speed up and slow down
# (±0.01 m/s), a/d turn (±0.1 rad/s), space or s stops, Ctrl-C ends the run and puts the
# terminal back as it was. The other nodes' lines keep scrolling above. The base runs in real
# time, so the run lasts as long as you drive (or `--for 60s`). Watch it live with
# `--rerun web` (a browser) or `--rerun spawn`; by default it records to out/teleop/teleop.rrd.
# It leaves in out/teleop/: map.pgm + map.yaml (map_server), truth.tum, odom.tum, estimate.tum
# and the summaries.
#
# Without a terminal (a pipe, CI), teleop reads its keys from the launcher's standard input:
#   printf 'wwwww' | cargo run --release -- run dataflows/teleop.yaml --for 20s
namespace: teleop
nodes:
  - id: rerun
    node: rerun-mirror
    params:
      sink: { save: ../out/teleop/teleop.rrd }
      world: &world ../worlds/house.yaml
      odom_start: &start [0.7, 3.1, 0.0]
      summary_path: ../out/teleop/mirror-summary.json
  - id: base
    node: base-plant
    params:
      world: *world
      time: realtime               # paced by the wall clock: the keyboard is
      dt_s: 0.02
      odom_noise: { sigma: 0.02, left_bias: 0.01, right_bias: -0.01 }
      seed: 7
      trajectory_path: ../out/teleop/truth.tum
      odom_trajectory_path: ../out/teleop/odom.tum
      trajectory_period_s: 0.1
      summary_path: ../out/teleop/base-summary.json
    inputs:
      cmd_vel: teleop/cmd_vel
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
      initial_pose: *start           # the world's start: the map frame is the world's
      save_path: ../out/teleop/map
      trajectory_path: ../out/teleop/estimate.tum
      summary_path: ../out/teleop/mapper-summary.json
    inputs:
      scan: lidar/scan
      odom: base/odom
  - id: teleop
    node: teleop                     # KindSpec::terminal: it gets the keyboard
