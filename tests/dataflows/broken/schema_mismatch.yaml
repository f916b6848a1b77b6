# expect: 9:14 | expects `beamflow/JointState/v1`, but `target/truth` publishes `beamflow/Target/v1`
namespace: broken
nodes:
  - id: target
    node: target-motion
  - id: logger
    command: [sh, -c, "cat > /dev/null"]
    inputs:
      state: { from: target/truth, schema: beamflow/JointState/v1 }
