# expect: 7:14 | input `clock` of node `target` expects `beamflow/JointState/v1`, but `tracker/setpoint` publishes `beamflow/JointSetpoint/v1`
namespace: broken
nodes:
  - id: target
    node: target-motion
    inputs:
      clock: tracker/setpoint
  - id: tracker
    external: true
    outputs: { setpoint: beamflow/JointSetpoint/v1 }
