# expect: 7:14 | names node `plnat`, which does not exist | did you mean `plant`
namespace: broken
nodes:
  - id: target
    node: target-motion
    inputs:
      clock: plnat/state
  - id: plant
    external: true
    outputs: { state: beamflow/JointState/v1 }
