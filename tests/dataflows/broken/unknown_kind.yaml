# expect: 5:11 | unknown node kind `target-motoin` | did you mean `target-motion`
namespace: broken
nodes:
  - id: target
    node: target-motoin
