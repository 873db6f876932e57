# craft_8c (see craft_8c.yaml: CRAFT's published 8-cable suspended configuration) with what
# the rigid_body estimator needs, for its 8-cable benchmark (bench/estimator_cost.py,
# bench/node_rate.py --dynamics-model rigid_body). ASSUMED values, as in
# craft_like_4c_dynamic.yaml (the paper publishes none of them): the same 0.28 x 0.28 x 0.20 m
# box of 7.515 kg for the inertia, 6 N s cable damping, the same IMU mount.
robot:
  name: craft_8c_dynamic
  base_frame: cdpr_base
  platform_frame: cdpr_platform
platform:
  mass: 7.515
  center_of_mass: [0.0, 0.0, 0.0]
  inertia: [[0.074148, 0.0, 0.0], [0.0, 0.074148, 0.0], [0.0, 0.0, 0.098196]]  # kg m^2, assumed
cable_properties:
  elastic_modulus: 45.0e9
  diameter: 0.7e-3
  tension_min: 1.0
  tension_max: 86.0
  damping: 6.0                     # N s, Kelvin-Voigt (assumed)
imu:
  frame_id: cdpr_imu
  position: [0.05, -0.04, -0.08]   # m, platform frame (assumed)
  orientation: [0.0, 0.0, 1.5707963267948966]  # rad, roll pitch yaw of the IMU axes
cables:
  - name: cable_1
    joint: winch_1
    exit_point: [0.37925, 0.01034, 2.77973]
    anchor_point: [0.12110, -0.17183, -0.08287]
  - name: cable_2
    joint: winch_2
    exit_point: [0.05785, 0.31343, 2.77740]
    anchor_point: [-0.17299, 0.11278, 0.09556]
  - name: cable_3
    joint: winch_3
    exit_point: [0.05316, 3.93468, 2.78177]
    anchor_point: [-0.17026, -0.11137, -0.07277]
  - name: cable_4
    joint: winch_4
    exit_point: [0.36528, 4.25191, 2.78464]
    anchor_point: [0.11399, 0.17211, 0.09371]
  - name: cable_5
    joint: winch_5
    exit_point: [3.37292, 4.24985, 2.78599]
    anchor_point: [-0.11777, 0.17229, -0.07297]
  - name: cable_6
    joint: winch_6
    exit_point: [3.68903, 3.95024, 2.78387]
    anchor_point: [0.17314, -0.10911, 0.08980]
  - name: cable_7
    joint: winch_7
    exit_point: [3.69809, 0.31539, 2.78740]
    anchor_point: [0.17187, 0.11739, -0.07403]
  - name: cable_8
    joint: winch_8
    exit_point: [3.38582, 0.00868, 2.78214]
    anchor_point: [-0.10973, -0.17267, 0.09110]
