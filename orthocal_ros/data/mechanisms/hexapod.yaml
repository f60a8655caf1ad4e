# A Gough-Stewart hexapod (six prismatic struts, model/hexapod.py). Nominal geometry: LinuxCNC's
# generalised hexapod simulator (GitHub LinuxCNC/linuxcnc, configs/sim/axis/vismach/hexapod-sim:
# kinematics.hal gives the genhexkins base and platform joints in inches, hexapod.ini LINEAR_UNITS
# inch, HOME z = 20 in and the struts' home length 29.7466 in), converted to metres: a 3-6
# hexapod whose base joints are paired (legs 6 and 1, 2 and 3, 4 and 5 share a point on a
# 26.5 in = 673 mm circle) and whose platform joints lie on an 11.54 in = 293 mm circle, 20 in =
# 508 mm above the base at home. Base frame: origin at the platform's home pose, z up.
# CHOSEN, not from the simulator: the struts' stroke, the joints' cone, the workspace (a 160 mm
# position box, +-10 deg about each axis) and the camera.
family: hexapod
joints:
  names: [leg_1, leg_2, leg_3, leg_4, leg_5, leg_6]
  actuator_range: [-0.20, 0.20]      # m of strut travel about its home length (chosen)
  max_joint_angle_deg: 30.0          # strut from its home direction, both joints (chosen)
geometry:
  base_joints: [[-0.58293, 0.33655, 0.0], [0.58293, 0.33655, 0.0], [0.58293, 0.33655, 0.0],
                [0.0, -0.6731, 0.0], [0.0, -0.6731, 0.0], [-0.58293, 0.33655, 0.0]]
  platform_joints: [[-0.0254, 0.2921, 0.0], [0.0254, 0.2921, 0.0], [0.26566, -0.12405, 0.0],
                    [0.24026, -0.16805, 0.0], [-0.24026, -0.16805, 0.0],
                    [-0.26566, -0.12405, 0.0]]
  home_height: 0.508
  orientation_range_deg: 10.0
workspace:
  box: [-0.08, 0.08]
  home: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
camera:
  centre: [0.45, -0.45, 0.75]        # chosen: above and beside, looking down at the board
