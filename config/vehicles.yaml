# Vehicles the service's config/default.yaml does not describe: python -m kinojgm_onboard.bench
# vehicles --vehicles FILE flies the Table II flights on each. A cell is a partial SITL
# config (config/sim.yaml's vehicle, physics and inner_loop keys); what it leaves out is
# config/sim.yaml's default. The service is told none of it (its vehicle: stays the
# default 1 kg, 0.0049 kg m^2, hover thrust 0.49). Inertias are multiples of the service's;
# "rate loop K/s" sets rate_p = K x inertia with the allocation told the true rotors
# (inner_loop.rotor_ct_N = the rotor's thrust at full throttle), so K is the rate loop's
# gain in 1/s.
sitl default (X500 class):
  {}
inertia x1:
  vehicle: {mass_kg: 1.0, inertia_kgm2: [0.0049, 0.0049, 0.0088]}
inertia x2:
  vehicle: {mass_kg: 1.0, inertia_kgm2: [0.0098, 0.0098, 0.0176]}
inertia x5:
  vehicle: {mass_kg: 1.0, inertia_kgm2: [0.0245, 0.0245, 0.044]}
mass -20 %:
  vehicle: {mass_kg: 0.8, inertia_kgm2: [0.0049, 0.0049, 0.0088]}
mass +20 %:
  vehicle: {mass_kg: 1.2, inertia_kgm2: [0.0049, 0.0049, 0.0088]}
hover thrust 0.35:
  physics: {hover_thrust: 0.35}
hover thrust 0.65:
  physics: {hover_thrust: 0.65}
rate loop 10/s, motors 80 ms:
  vehicle: {mass_kg: 1.0, inertia_kgm2: [0.0049, 0.0049, 0.0088]}
  physics: {motor_time_constant_s: 0.08}
  inner_loop: {rate_p: [0.049, 0.049, 0.088], rate_i: [0.0, 0.0, 0.0], rotor_ct_N: 7.018}
rate loop 25/s, motors 30 ms:
  vehicle: {mass_kg: 1.0, inertia_kgm2: [0.0049, 0.0049, 0.0088]}
  physics: {motor_time_constant_s: 0.03}
  inner_loop: {rate_p: [0.1225, 0.1225, 0.22], rate_i: [0.0, 0.0, 0.0], rotor_ct_N: 7.018}
rotorpy px4_sihsim_quadx:
  physics: {backend: rotorpy, rotorpy_airframe: px4_sihsim_quadx}
rotorpy hummingbird:
  physics: {backend: rotorpy, rotorpy_airframe: hummingbird}
