# A whole treatment (issue 13): the plan plans/cyberknife-example.yaml (50 Gy in 5 fractions,
# one fraction a run: 20 beams on 12 nodes in 3 paths, 1521 MU) delivered to a breathing target in the CyberKnife room. The treatment node
# sends the tracker from node to node (time-optimal joint moves), the tracker aims from each
# node, and the beam is gated on tracking health, the error to the predicted target (1 mm) and
# the proximity monitor's interlock; MU accumulate at 1000 MU/min. An X-ray image pair each
# second gives the patient's offset: beyond 2 mm the beam goes off and the couch corrects it.
# The run ends when the plan is delivered (about 110 s of simulated time).
#
#   cargo run --release -- run dataflows/treatment.yaml
#
# Writes out/treatment/record.json (per beam planned and delivered MU, beam-on time, pauses and
# why; the moves; the minimum distance; total and beam-on time), out/treatment/evaluation.json
# (the evaluator's scores from the streams: the true error on every beam-on state, MU from the
# beam-on periods), out/treatment/dose-summary.json, dose.nrrd and dvh.png (the dose node), and
# the plant's, tracker's and monitor's summaries.
namespace: treatment
duration: 300s
nodes:
  - id: plant
    node: arm-plant
    cpu_affinity: [0]            # plant and PID (the critical path) share a CPU: README, "Tumour tracking"
    params:
      model: &model ../models/lbr-iiwa-report.yaml   # or ../models/lbr-iiwa7.yaml
      time: lockstep                           # starts at the model's home pose
      summary_path: ../out/treatment/plant-summary.json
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
      proximity: monitor/proximity             # its interlock holds the arm where it is
  - id: tracker
    node: ik-tracker
    cpu_affinity: [1]
    params:
      model: *model
      sad_m: 0.8                               # beam source 800 mm from the target
      position_gain: 30                        # command-side pose loop, 1/s
      orientation_gain: 30
      score_after_s: 2.0
      summary_path: ../out/treatment/tracking-summary.json
    inputs:
      state: plant/state
      target: target/observed
      truth: target/truth
      aim: treatment/aim                       # the node to go to and aim from
      proximity: monitor/proximity             # its interlock holds the arm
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
      # The room's X-ray pair: the patient's offset from the planned position every period_s
      # (the treatment's setup check). `shift: { at_s: 30, offset_m: [0.005, 0, 0] }` here
      # injects a 5 mm patient shift (tests/treatment.rs).
      imaging: { period_s: 1.0, latency_s: 0.115, noise_m: 0.0001, seed: 2, planned_m: [1.0986374, 0.0, -0.0436597] }
    inputs:
      clock: plant/state
      couch: couch/state                       # the patient and the target ride on the couch
  # Scores the run from the streams, apart from the tracker's own figures (nodes/evaluator):
  # beam-to-target error from the measured joints and the truth, limits on what was commanded.
  - id: evaluator
    node: evaluator
    cpu_affinity: [1]
    params:
      model: *model
      sad_m: 0.8
      score_after_s: 0.0                       # every beam-on state is scored
      beam_limit_mm: 2.0                       # no beam-on state with a true error above this
      summary_path: ../out/treatment/evaluation.json
    inputs:
      state: plant/state
      truth: target/truth
      effort: pid/effort
      setpoint: tracker/setpoint
      beam: treatment/beam
  - id: monitor
    node: proximity-monitor
    cpu_affinity: [1]
    restart: on-failure                        # while it is away the beam is off and the arm holds
    params:
      model: *model
      room: ../rooms/cyberknife.yaml
      interlock_m: 0.03                        # beam off, arm holds below 30 mm
      release_m: 0.04
      stale_ms: 200                            # no state for 200 ms: interlock (realtime)
      lockstep_stale_ms: 2000                  # in lockstep (nodes/proximity-monitor/README.md)
      summary_path: ../out/treatment/proximity-summary.json
    inputs:
      state: plant/state
      couch: couch/state                       # the couch and the patient move with it
  - id: couch                                  # the RoboCouch (nodes/couch-plant), at its home pose
    node: couch-plant
    cpu_affinity: [1]
    params:
      summary_path: ../out/treatment/couch-summary.json
    inputs:
      clock: plant/state
      proximity: monitor/proximity             # the monitor stops the couch too
      command: treatment/couch_command         # setup corrections
  - id: treatment
    node: treatment
    cpu_affinity: [1]
    params:
      model: *model
      plan: ../plans/cyberknife-example.yaml
      room: ../rooms/cyberknife.yaml           # each move's clearance is checked and recorded
      gate_mm: 1.0                             # beam on only under 1 mm to the predicted target
      mu_per_min: 1000                         # CyberKnife's dose rate
      settle_ms: 20
      speed_fraction: 0.5                      # transit speed, of each joint's limit
      accel_rad_s2: 1.0                        # an assumption: KUKA publishes none
      shift_limit_mm: 2.0                      # an image offset beyond this: beam off, couch corrects
      rotation_limit_deg: 1.0
      record_path: ../out/treatment/record.json
    inputs:
      state: plant/state
      tracking: tracker/status
      proximity: monitor/proximity
      imaging: target/imaging                  # each X-ray pair's offset of the patient
      couch: couch/state
  # The dose the moving tumour got, from the beam log (nodes/dose): each beam-on MU at the pose
  # of the measured joints in the tumour's frame (the true target), the CyberKnife ray-trace
  # model on a 2 mm grid at the end; GTV/PTV/ring figures, TCP, gamma against the planned dose.
  - id: dose
    node: dose
    cpu_affinity: [1]
    params:
      model: *model
      plan: ../plans/cyberknife-example.yaml
      summary_path: ../out/treatment/dose-summary.json
      grid_path: ../out/treatment/dose.nrrd     # 3D Slicer, pynrrd: the world frame in mm
      dvh_path: ../out/treatment/dvh.png
    inputs:
      state: plant/state
      truth: target/truth
      beam: treatment/beam
  # Every stream into out/treatment/treatment.rrd (`rerun out/treatment/treatment.rrd`), with the
  # room and the plan drawn; `beamflow run … --rerun web` serves it live instead.
  - id: rerun
    node: rerun-mirror
    params:
      sink: { save: ../out/treatment/treatment.rrd }
      model: *model
      room: ../rooms/cyberknife.yaml
      plan: ../plans/cyberknife-example.yaml
      gate_mm: 1.0
      draw_hz: 20
      summary_path: ../out/treatment/mirror-summary.json
