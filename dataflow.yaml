# The default beamflow dataflow: runs unattended and stops by itself.
#
#   cargo run --release -- run dataflow.yaml
#
# Today it is the tumour-tracking system of the report (dataflows/tracking.yaml: breathing
# target, 115 ms imaging latency, the report's 6-DOF arm, 1 kHz loop over Zenoh in lockstep);
# 20 s of simulated time. It writes out/tracking-summary.json (beam-to-target error) and
# out/plant-summary.json (real-time factor, per-tick latency). The mapping half and the Rerun
# mirror join it as their issues land; see README.md and ARCHITECTURE.md.
namespace: demo
duration: 20s
nodes:
  - id: plant
    node: arm-plant
    params:
      model: &model models/lbr-iiwa-report.yaml   # or models/lbr-iiwa7.yaml (the 7-DOF iiwa 7)
      time: lockstep
      summary_path: out/plant-summary.json
    inputs:
      effort: pid/effort
  - id: pid
    node: joint-pid
    params:
      model: *model
      omega_rad_s: 100           # gains tuned from the model (nodes/joint-pid/README.md)
      integral_zero_rad_s: 2
    inputs:
      state: plant/state
      setpoint: tracker/setpoint
  - id: tracker
    node: ik-tracker
    params:
      model: *model
      position_gain: 30
      orientation_gain: 30
      sad_m: 0.8
      score_after_s: 2.0
      summary_path: out/tracking-summary.json
    inputs:
      state: plant/state
      target: target/observed
      truth: target/truth
  - id: target
    node: target-motion
    params:
      rate_hz: 100
      motion:
        mode: breathing
        center_m: [1.0986374, 0.0, -0.0436597]
        direction: [0.0, 1.0, 0.0]
        amplitude_m: 0.02
        period_s: 4.0
        n: 2
      observed: { latency_s: 0.115, rate_hz: 26, noise_m: 0.0001, seed: 1 }
    inputs:
      clock: plant/state
