# expect: 8:7 | parameter `radius_m`: unknown field `radius_m`
namespace: broken
nodes:
  - id: target
    node: target-motion
    params:
      rate_hz: 100
      radius_m: 0.1
