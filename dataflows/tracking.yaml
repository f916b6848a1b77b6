# Tumour tracking, CyberKnife-Synchrony style: the arm keeps the linac's beam on a target that
# moves with breathing, closed over Zenoh at 1 kHz.
#
#   cargo run --release -- run dataflows/tracking.yaml            (20 s of simulated time)
#
# The report's 6-DOF arm by default. The real 7-DOF iiwa 7 R800 is a one-line switch: set the
# `model` anchor below to ../models/lbr-iiwa7.yaml. Each model gives its start pose (`home`),
# and the PID tunes its gains from the model's mass matrix there.
namespace: tracking
duration: 20s
nodes:
  - id: plant
    node: arm-plant
    cpu_affinity: [0]            # plant and PID (the critical path) share a CPU: README, "Tumour tracking"
    params:
      model: &model ../models/lbr-iiwa-report.yaml   # or ../models/lbr-iiwa7.yaml
      time: lockstep                           # starts at the model's home pose
      summary_path: ../out/tracking/plant-summary.json
    inputs:
      effort: { from: pid/effort, max_age: 20ms }   # no valid effort for 20 ms: the arm brakes
  - id: pid
    node: joint-pid
    cpu_affinity: [0]
    params:
      model: *model
      # Gains tuned from the model: ω_n = 100 rad/s, ζ = 1 on M's diagonal at the home pose
      # (kp = Iω², kd = 2Iω), integral zero at 2 rad/s; or list kp, ki, kd per joint. The PID
      # scales its loop down each tick to keep it stable on the coupled arm (about ×0.45 here)
      # and feeds the model's inverse dynamics forward (nodes/joint-pid/README.md).
      omega_rad_s: 100
      integral_zero_rad_s: 2
    inputs:
      state: plant/state
      setpoint: tracker/setpoint
  - id: tracker
    node: ik-tracker
    cpu_affinity: [1]
    params:
      model: *model
      sad_m: 0.8                               # beam source 800 mm from the target
      position_gain: 30                        # command-side pose loop, 1/s
      orientation_gain: 30
      score_after_s: 2.0
      summary_path: ../out/tracking/tracking-summary.json
    inputs:
      state: plant/state
      target: target/observed
      truth: target/truth
  - id: target
    node: target-motion
    cpu_affinity: [1]
    params:
      rate_hz: 100                             # truth (the tracker extrapolates it by its velocity)
      motion:
        mode: breathing                        # Lujan: z0 − b cos⁴(πt/τ − φ)
        center_m: [1.0986374, 0.0, -0.0436597] # 800 mm along the beam at the start pose
        direction: [0.0, 1.0, 0.0]             # superior–inferior, along the couch
        amplitude_m: 0.02                      # 20 mm peak to peak
        period_s: 4.0
        n: 2
      observed: { latency_s: 0.115, rate_hz: 26, noise_m: 0.0001, seed: 1 }
    inputs:
      clock: plant/state
  # Scores the run from the streams, apart from the tracker's own figures (nodes/evaluator):
  # beam-to-target error from the measured joints and the truth, limits on what was commanded.
  - id: evaluator
    node: evaluator
    cpu_affinity: [1]
    params:
      model: *model
      sad_m: 0.8
      score_after_s: 2.0
      summary_path: ../out/tracking/evaluation.json
    inputs:
      state: plant/state
      truth: target/truth
      effort: pid/effort
      setpoint: tracker/setpoint
      status: tracker/status
