# The default beamflow dataflow: runs unattended and stops by itself.
#
#   cargo run --release -- run dataflow.yaml
#
# Today it holds the target-motion node of the tracking system (the report's circle). The IK
# tracker, joint PID, arm plant, the mapping half and the Rerun mirror join it as their issues
# land; see README.md and ARCHITECTURE.md.
namespace: demo
duration: 10s
nodes:
  - id: target
    node: target-motion
    params:
      rate_hz: 100
      motion:
        mode: circle      # the report's validation motion
        center_m: [0.5, 0.0, 0.5]
        radius_m: 0.1     # 100 mm
        period_s: 5.0     # one turn in 5 s
