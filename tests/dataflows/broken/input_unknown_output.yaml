# expect: 7:14 | names output `states` of `plant`, which it does not have | did you mean `state`
namespace: broken
nodes:
  - id: target
    node: target-motion
    inputs:
      clock: plant/states
  - id: plant
    external: true
    outputs: { state: beamflow/JointState/v1 }
