# expect: 7:7 | kind `target-motion` has no input `clk` | did you mean `clock`
namespace: broken
nodes:
  - id: target
    node: target-motion
    inputs:
      clk: plant/state
  - id: plant
    external: true
    outputs: { state: beamflow/JointState/v1 }
