# The robot of Mishra & Caro 2022 (section 6, Table 1) as far as the paper
# publishes it. The paper gives NO exit- or anchor-point coordinates: here the
# exit points are the top corners of the 4.24 x 3.67 x 2.76 m frame and the
# anchor points the top corners of the 0.28 x 0.28 x 0.20 m platform, base
# origin at the centre of the floor, P at the centre of the platform box.
# Mass, E_0, d_0, tension bounds and r are the paper's (Table 1, section 2).
# The real CRAFT's published 8-cable geometry is in craft_8c.yaml.
robot:
  name: craft_like_4c
  base_frame: cdpr_base
  platform_frame: cdpr_platform
platform:
  mass: 7.515                      # kg, m_E (Table 1)
  center_of_mass: [0.0, 0.0, 0.0]  # m, platform frame (the paper puts it at P)
  # m. Table 1 gives r = 0.396 m; eq. 5's definition with these assumed
  # anchors would give 0.222 m. We keep the paper's value.
  characteristic_length: 0.396
cable_properties:
  elastic_modulus: 45.0e9          # Pa, E_0 (Table 1)
  diameter: 0.7e-3                 # m, d_0 (Table 1)
  tension_min: 1.0                 # N (section 2)
  tension_max: 86.0                # N (section 2)
cables:
  - name: cable_1
    joint: winch_1
    exit_point: [2.12, 1.835, 2.76]
    anchor_point: [0.14, 0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
  - name: cable_2
    joint: winch_2
    exit_point: [-2.12, 1.835, 2.76]
    anchor_point: [-0.14, 0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
  - name: cable_3
    joint: winch_3
    exit_point: [-2.12, -1.835, 2.76]
    anchor_point: [-0.14, -0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
  - name: cable_4
    joint: winch_4
    exit_point: [2.12, -1.835, 2.76]
    anchor_point: [0.14, -0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
