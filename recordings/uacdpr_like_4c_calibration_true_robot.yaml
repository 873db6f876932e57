# SIMULATED "true" robot of uacdpr_like_4c_calibration.mcap: the nominal uacdpr_like_4c.yaml
# perturbed with seed 3 and 1-sigma tolerances {'exit_point': 0.003, 'anchor_point': 0.001, 'length_offset': 0.002, 'length_per_unit': 0.002, 'center_of_mass': 0.003, 'mass': 0.03, 'stiffness_factor': 0.05};
# load cells: gain bias 0.08, gain sigma 0.03, offset sigma 2.0 N;
# IMU mount sigma 0.3 deg. Not a measured robot.
robot: {name: uacdpr_like_4c, base_frame: cdpr_base, platform_frame: cdpr_platform}
platform:
  mass: 13.261340698383107
  center_of_mass: [0.0026476169023694515, 0.0017410500485726974, 0.17027455010984707]
  characteristic_length: 0.3234192325759246
cable_properties: {elastic_modulus: 25757756539.734356, diameter: 0.002, tension_min: 5.0, tension_max: 400.0}
cables:
- name: cable_1
  joint: winch_1
  exit_point: [1.0561227573641556, 1.1423330049060574, 1.8412542965401775]
  anchor_point: [0.1394322303938721, 0.14954735070788955, 0.24978440283691022]
  length_offset: -0.004039972258294502
  length_per_unit: 0.9995361352447116
  load_cell_gain: 1.062286371527428
  load_cell_offset: -1.2982145864322758
  pulley:
    radius: 0.03
    axis: [0.0, 0.0, -1.0]
- name: cable_2
  joint: winch_2
  exit_point: [-1.052595639228825, 1.1599689985499346, 1.840677359839684]
  anchor_point: [-0.1403526307943416, 0.14971871258184866, 0.24933195365389105]
  length_offset: -0.002110301102410243
  length_per_unit: 0.9992183980455307
  load_cell_gain: 1.0941391077009406
  load_cell_offset: -0.9720115561081314
  pulley:
    radius: 0.03
    axis: [0.0, 0.0, -1.0]
- name: cable_3
  joint: winch_3
  exit_point: [-1.0485541638344797, -1.15071566081972, 1.8428732761088793]
  anchor_point: [-0.1401998021290666, -0.14997574043492334, 0.2515458208512128]
  length_offset: 0.0010902110453752892
  length_per_unit: 0.9989895425287719
  load_cell_gain: 1.025696934724756
  load_cell_offset: 2.9181783794241625
  pulley:
    radius: 0.03
    axis: [0.0, 0.0, -1.0]
- name: cable_4
  joint: winch_4
  exit_point: [1.049451483076207, -1.1483784246047355, 1.8458052641022966]
  anchor_point: [0.1397303796726581, -0.1502435586790791, 0.2510023136012757]
  length_offset: -0.0017729198863211742
  length_per_unit: 0.9994165595351203
  load_cell_gain: 1.0750146027371048
  load_cell_offset: -3.5193515798803783
  pulley:
    radius: 0.03
    axis: [0.0, 0.0, -1.0]
imu:
  frame_id: inclinometer_link
  position: [0.06, -0.04, 0.25]
  orientation: [0.0005982581108732588, 0.008868697371128085, 1.5710408347244507]
