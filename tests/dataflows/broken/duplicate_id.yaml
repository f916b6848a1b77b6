# expect: 6:9 | duplicate node id `target` | first defined at 4:9
namespace: broken
nodes:
  - id: target
    node: target-motion
  - id: target
    node: target-motion
