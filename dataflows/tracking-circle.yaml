# The report's validation motion as a target stream, logged by a `command:` node.
#
#   cargo run --release -- run dataflows/tracking-circle.yaml --for 10s
#
# `logger` is any executable: here `python3` printing each sample's position, reading the
# environment the launcher gives it (see README, "Swapping a node"). It needs
# `pip install eclipse-zenoh cbor2`.
namespace: circle
nodes:
  - id: target
    node: target-motion
    params:
      rate_hz: 50
      motion: { mode: circle, center_m: [0.5, 0.0, 0.5], radius_m: 0.1, period_s: 5.0 }
  - id: logger
    command: [python3, "{dataflow_dir}/../examples/python/print_targets.py"]
    inputs:
      target: { from: target/truth, schema: beamflow/Target/v1 }
