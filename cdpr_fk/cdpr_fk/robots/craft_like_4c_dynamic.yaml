# craft_like_4c (see craft_like_4c.yaml: the CRAFT-like geometry of Mishra & Caro 2022)
# with what a moving platform needs (issue 15, docs/dynamics.md). ASSUMED values, not
# measured (the paper publishes none of them):
# - platform.inertia: a uniform 0.28 x 0.28 x 0.20 m box of the paper's 7.515 kg about its
#   centre (= P = the centre of mass): Ixx = Iyy = m (0.28^2 + 0.20^2) / 12, Izz = m 2 0.28^2 / 12;
# - cable_properties.damping: 6 N s per cable (Kelvin-Voigt; at z = 1 m it gives the 4.7 Hz
#   vertical mode 0.5 % of critical damping, the 2.4-2.7 Hz tilt modes under 0.05 %);
# - imu: mounted under the platform, off P, turned 90 deg about the platform's z axis.
robot:
  name: craft_like_4c_dynamic
  base_frame: cdpr_base
  platform_frame: cdpr_platform
platform:
  mass: 7.515                      # kg, m_E (Table 1)
  center_of_mass: [0.0, 0.0, 0.0]  # m, platform frame (the paper puts it at P)
  # m. Table 1 gives r = 0.396 m; eq. 5's definition with these assumed
  # anchors would give 0.222 m. We keep the paper's value.
  characteristic_length: 0.396
  inertia: [[0.074148, 0.0, 0.0], [0.0, 0.074148, 0.0], [0.0, 0.0, 0.098196]]  # kg m^2, assumed
cable_properties:
  elastic_modulus: 45.0e9          # Pa, E_0 (Table 1)
  diameter: 0.7e-3                 # m, d_0 (Table 1)
  tension_min: 1.0                 # N (section 2)
  tension_max: 86.0                # N (section 2)
  damping: 6.0                     # N s, Kelvin-Voigt (assumed)
imu:
  frame_id: cdpr_imu
  position: [0.05, -0.04, -0.08]   # m, platform frame (assumed)
  orientation: [0.0, 0.0, 1.5707963267948966]  # rad, roll pitch yaw of the IMU axes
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
