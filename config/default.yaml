# kinojgm-onboard service settings: every key, with its default.
# Units are SI; frames ENU (world) and FLU (body).
# Regenerate with: kinojgm-onboard default-config > config/default.yaml

# vehicle name used in zenoh keys kinojgm/<name>/...
vehicle_name: uav1

# the vehicle's physical parameters
vehicle:
  # vehicle mass m [0.05 .. 50.0]
  mass_kg: 1.0
  # diagonal of the inertia J about body x, y, z [1e-06 .. 10.0]
  inertia_kgm2: [0.0049, 0.0049, 0.0088]
  # centre-to-rotor distance [0.02 .. 2.0]
  arm_length_m: 0.15
  # lowest thrust of one rotor [0.0 .. 100.0]
  rotor_thrust_min_N: 0.0
  # highest thrust of one rotor [0.01 .. 200.0]
  rotor_thrust_max_N: 5.0
  # yaw reaction torque per newton of rotor thrust [0.0 .. 1.0]
  torque_coeff_m: 0.016
  # radius of the sphere that bounds the vehicle (collisions, map inflation) [0.01 .. 5.0]
  radius_m: 0.2
