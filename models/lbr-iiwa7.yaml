# The KUKA LBR iiwa 7 R800 for beamflow: an arm profile, i.e. its URDF and what URDF has no place
# for. `model: ../models/lbr-iiwa7.yaml` in a dataflow switches the tracking system to this arm.
urdf: lbr-iiwa7-r800.urdf
# Start pose of the tracking dataflows: elbow and wrist bent so that the beam point, 800 mm
# along the tool's z, lies within 80 mm of the report arm's (the tracker moves it onto the
# target in the first second).
home_deg: [0, 30, 0, -60, 0, 60, 0]
