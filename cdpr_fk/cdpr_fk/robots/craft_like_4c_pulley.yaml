# The CRAFT-like robot of craft_like_4c.yaml with a swivel pulley at every
# exit point. The paper (Mishra & Caro 2022) gives NO pulley data; ASSUMED here:
# radius 25 mm (axle to cable centreline) on all four cables, swivel axes
# vertical, [0, 0, 1]: each cable comes up the frame post from its winch, meets
# the pulley at the exit point travelling upward, wraps over the pulley and
# goes down to the platform (wrap angle 90 deg + the cable's angle below
# horizontal). Everything else is craft_like_4c.yaml's.
robot:
  name: craft_like_4c_pulley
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
    pulley:
      radius: 0.025                # m, assumed
      axis: [0.0, 0.0, 1.0]        # assumed: vertical, cable travels upward at the exit point
  - name: cable_2
    joint: winch_2
    exit_point: [-2.12, 1.835, 2.76]
    anchor_point: [-0.14, 0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.025                # m, assumed
      axis: [0.0, 0.0, 1.0]        # assumed: vertical, cable travels upward at the exit point
  - name: cable_3
    joint: winch_3
    exit_point: [-2.12, -1.835, 2.76]
    anchor_point: [-0.14, -0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.025                # m, assumed
      axis: [0.0, 0.0, 1.0]        # assumed: vertical, cable travels upward at the exit point
  - name: cable_4
    joint: winch_4
    exit_point: [2.12, -1.835, 2.76]
    anchor_point: [0.14, -0.14, 0.10]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.025                # m, assumed
      axis: [0.0, 0.0, 1.0]        # assumed: vertical, cable travels upward at the exit point
