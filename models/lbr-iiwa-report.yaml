# The arm of the seed report, exactly as it gives it: standard DH (report section 3.2, its
# A_i = Rot_z(θ) Trans_z(d) Trans_x(a) Rot_x(α)), joint 3 locked at 0, so six moving joints
# θ1 θ2 θ4 θ5 θ6 θ7, and 4 kg per link (its section 9, `m1..m6`, with g = 9.81).
#
# Choices where the report is inconsistent (see models/README.md):
# - Tables 2 and 3 list "joints 1-6" with the values of the real LBR iiwa's axes A1-A6, but the
#   model moves A1, A2, A4, A5, A6, A7 (A3 locked). Limits are taken per physical axis: θ4 gets
#   A4's ±120° and 130°/s, θ7 gets A7's ±175° and 180°/s (KUKA LBR iiwa 7 R800 data sheet).
# - Table 2 gives joint 4 as "2.27 rad/s (30°/s)": 2.27 rad/s is 130°/s, which is also A4's
#   data-sheet speed; 130°/s is used, "30" is a typo.
# - The report gives no torque limits; the data sheet's are used per axis (176/176/110/110/40/40).
# - The report gives no inertia tensors: each link is a uniform solid cylinder of radius
#   `link_radius_m` along its DH segment (a sphere where the segment is empty), with the mass at
#   the segment's midpoint — the report's own lumping ("we average out the z co-ordinates").
# - The report's six 4 kg links are the segments O0O1, O1O2, O2O4, O4O5, O5O6, O6O7 (its P1-P6);
#   the empty segment O3O4 carries no mass, so the arm weighs 24 kg (data sheet: 23.9 kg).
name: lbr-iiwa-report
source: "seed report, section 3.2 (DH table, Tables 2 and 3) and section 9 (masses, g)"
convention: standard
length_unit: mm
angle_unit: deg
gravity_m_s2: 9.81
link_radius_m: 0.06
joints:
  - { name: theta1, alpha: -90, a: 0, d: 360,   lower: -170, upper: 170, velocity: 98,  effort_nm: 176, mass_kg: 4 }
  - { name: theta2, alpha:  90, a: 0, d: 0,     lower: -120, upper: 120, velocity: 98,  effort_nm: 176, mass_kg: 4 }
  - { name: theta3, alpha:  90, a: 0, d: 420,   locked: 0,                                             mass_kg: 4 }
  - { name: theta4, alpha: -90, a: 0, d: 0,     lower: -120, upper: 120, velocity: 130, effort_nm: 110, mass_kg: 0 }
  - { name: theta5, alpha: -90, a: 0, d: 399.5, lower: -170, upper: 170, velocity: 140, effort_nm: 110, mass_kg: 4 }
  - { name: theta6, alpha:  90, a: 0, d: 0,     lower: -120, upper: 120, velocity: 180, effort_nm: 40,  mass_kg: 4 }
  - { name: theta7, alpha:   0, a: 0, d: 205.5, lower: -175, upper: 175, velocity: 180, effort_nm: 40,  mass_kg: 4 }
# The tool (linac) frame: the report's tool frame has its origin at the X-ray source with z along
# the beam; it is DH frame 7.
tool: { xyz: [0, 0, 0], rpy: [0, 0, 0] }
# The start pose of the tracking dataflows (the report's, with the locked joint 3 left out); the
# plant starts here unless its `q0_deg` says otherwise.
home: [0, 30, -45, 0, 75, 0]
