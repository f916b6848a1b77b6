# expect: 7:15 | executable `./drivers/no-such-arm-driver` of node `arm` not found
namespace: broken
nodes:
  - id: target
    node: target-motion
  - id: arm
    command: [./drivers/no-such-arm-driver, --port, /dev/ttyUSB0]
