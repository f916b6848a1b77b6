# expect: 7:7 | did not find expected
namespace: broken
nodes:
  - id: target
    node: target-motion
    params: { rate_hz: 100
inputs: {}
