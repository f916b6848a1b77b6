# Tumour tracking, CyberKnife-Synchrony style: the arm keeps the linac's beam on a target that
# moves with breathing, closed over Zenoh at 1 kHz.
#
#   cargo run --release -- run dataflows/tracking.yaml            (20 s of simulated time)
#
# The report's 6-DOF arm by default. For the real 7-DOF iiwa, switch the `model` anchor below to
# ../models/lbr-iiwa7-r800.urdf (and q0_deg, kp/ki/kd to the commented 7-joint lines).
namespace: tracking
duration: 20s
nodes:
  - id: plant
    node: arm-plant
    params:
      model: &model ../models/lbr-iiwa-report.yaml
      q0_deg: [0, 30, -45, 0, 75, 0]          # the report's start pose
      # q0_deg: [0, 30, 0, -60, 0, 60, 0]     # iiwa 7
      time: lockstep
      summary_path: plant-summary.json
    inputs:
      effort: pid/effort
  - id: pid
    node: joint-pid
    params:
      model: *model
      # ω_n = 100 rad/s, ζ = 1 on M's diagonal at the start pose (kp = Iω², kd = 2Iω), integral
      # zero at 2 rad/s. The PID scales the PD part down each tick to keep its sampled loop
      # stable on the coupled arm (about ×0.45 here), and feeds the model's inverse dynamics
      # forward (nodes/joint-pid/README.md).
      kp: [38926.9, 62055.1, 16438.6, 693.4, 656.7, 72.0]
      ki: [77853.8, 124110.2, 32877.2, 1386.8, 1313.4, 144.0]
      kd: [778.538, 1241.102, 328.773, 13.867, 13.133, 1.44]
      # iiwa 7:
      # kp: [18650.27, 31294.66, 5170.28, 6405.72, 154.0, 98.62, 4.06]
      # ki: [37300.5, 62589.3, 10340.6, 12811.4, 308.0, 197.2, 8.1]
      # kd: [373.0055, 625.8932, 103.4056, 128.1145, 3.0801, 1.9724, 0.0812]
    inputs:
      state: plant/state
      setpoint: tracker/setpoint
  - id: tracker
    node: ik-tracker
    params:
      model: *model
      sad_m: 0.8                               # beam source 800 mm from the target
      position_gain: 30                        # command-side pose loop, 1/s
      orientation_gain: 30
      score_after_s: 2.0
      summary_path: tracking-summary.json
    inputs:
      state: plant/state
      target: target/observed
      truth: target/truth
  - id: target
    node: target-motion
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
