# expect: 6:5 | unknown field `parameters`
namespace: broken
nodes:
  - id: target
    node: target-motion
    parameters: { rate_hz: 100 }
