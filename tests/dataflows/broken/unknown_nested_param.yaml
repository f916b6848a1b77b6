# expect: 10:9 | parameter `motion.period`: unknown field `period`, expected one of
namespace: broken
nodes:
  - id: target
    node: target-motion
    params:
      motion:
        mode: circle
        center_m: [0.5, 0.0, 0.5]
        period: 5.0
