# expect: 7:15 | input `effort` of node `plant` | max_age `0ms` is not longer than zero | max_age: 20ms
namespace: broken
nodes:
  - id: plant
    node: arm-plant
    inputs:
      effort: { from: pid/effort, max_age: 0ms }
  - id: pid
    external: true
    outputs: { effort: beamflow/JointEffort/v1 }
