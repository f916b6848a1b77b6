# A CyberKnife-style treatment room for the report's arm (the 6-DOF LBR iiwa of
# models/lbr-iiwa-report.yaml), in the robot world frame: origin at the arm's base, x toward the
# couch, z up (REP-103), metres, degrees.
#
# Scale: a real CyberKnife carries its linac on a KUKA KR 240 (2.7 m reach) with SAD 800 mm; the
# iiwa reaches 0.8 m, so this room is laid out around the point the tracking dataflows aim at
# from the arm's home pose, 800 mm along the beam: (1.099, 0, -0.044). That point is the
# machine centre (the user frame's origin, where the imaging axes cross) and the tumour.
# Assumptions, not from a drawing: the room's, couch's, patient's and linac's sizes below.
name: cyberknife-iiwa
source: "the report, sections 4-5 (pedestal 412 mm, room, imaging at ±45°); sizes are assumptions stated per obstacle"
machine_centre_m: [1.099, 0.0, -0.044]
arm:
  link_radius_m: 0.06         # models/lbr-iiwa-report.yaml's link_radius_m (its inertia cylinders)
  linac_radius_m: 0.10        # assumption: a 0.2 m linac head
  linac_behind_m: 0.15        # assumption: head behind the source
  linac_ahead_m: 0.20         # assumption: secondary collimator ahead of the source
obstacles:
  # The report's 412 mm pedestal under the arm's base: the floor is 0.412 m below z = 0.
  - { name: pedestal, group: room, touches: [link1, link2],
      shape: { box: { centre_m: [0.0, 0.0, -0.206], size_m: [0.35, 0.35, 0.412] } } }
  - { name: floor, group: room, touches: [],
      shape: { box: { centre_m: [0.6, 0.0, -0.462], size_m: [4.0, 3.4, 0.1] } } }
  - { name: wall-back, group: room,
      shape: { box: { centre_m: [-0.95, 0.0, 0.6], size_m: [0.1, 3.4, 2.2] } } }
  - { name: wall-left, group: room,
      shape: { box: { centre_m: [0.6, 1.75, 0.6], size_m: [4.0, 0.1, 2.2] } } }
  - { name: wall-right, group: room,
      shape: { box: { centre_m: [0.6, -1.75, 0.6], size_m: [4.0, 0.1, 2.2] } } }
  - { name: ceiling, group: room,
      shape: { box: { centre_m: [0.6, 0.0, 1.75], size_m: [4.0, 3.4, 0.1] } } }
  # The couch: its top (a 0.5 × 1.9 m board, 5 cm thick) across the beam's workspace along y,
  # 12 cm below the target, on a column at its foot end.
  - { name: couch-top, group: couch,
      shape: { box: { centre_m: [1.10, 0.35, -0.189], size_m: [0.5, 1.9, 0.05] } } }
  - { name: couch-column, group: couch,
      shape: { box: { centre_m: [1.10, 1.0, -0.313], size_m: [0.3, 0.3, 0.2] } } }
  # The patient lying on the couch, head at -y: a 0.1 m-radius capsule for the trunk through
  # the target (the tumour is inside it), and a sphere for the head.
  - { name: patient-trunk, group: patient,
      shape: { capsule: { a_m: [1.10, -0.25, -0.064], b_m: [1.10, 0.95, -0.064], radius_m: 0.10 } } }
  - { name: patient-head, group: patient,
      shape: { sphere: { centre_m: [1.10, -0.42, -0.064], radius_m: 0.09 } } }
  # Imaging: two X-ray sources in the ceiling and two detectors in the floor, on axes at ±45°
  # from the vertical through the machine centre, in the y-z plane (as CyberKnife's orthogonal
  # pair). Sources 1.2 m from the centre along their axes; detectors flush with the floor.
  - { name: xray-source-a, group: imaging,
      shape: { sphere: { centre_m: [1.099, 0.849, 0.805], radius_m: 0.12 } } }
  - { name: xray-source-b, group: imaging,
      shape: { sphere: { centre_m: [1.099, -0.849, 0.805], radius_m: 0.12 } } }
  - { name: detector-a, group: imaging,
      shape: { box: { centre_m: [1.099, -0.368, -0.392], size_m: [0.45, 0.45, 0.04] } } }
  - { name: detector-b, group: imaging,
      shape: { box: { centre_m: [1.099, 0.368, -0.392], size_m: [0.45, 0.45, 0.04] } } }
