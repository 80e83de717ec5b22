# Paper Figs. 6-7: real actuators 20/(s+20), no compensation.
# Expect instability: the second mode grows until the rig's stroke limit trips (exit 1).
test:
  name: fig06-real-actuators-uncompensated
  description: Real actuators without compensation, same sweep; trips on stroke
  duration: 20.0
  substructure:          # numerical substructure: mass B and spring/damper b to r1
    kind: chain
    masses: [1.0]
    springs: [100.0]
    dampers: [0.15]
    dofs: [B]
    interface: B
  controller: {kind: direct}
  excitation:
    r1: {kind: none}
    r2: {kind: sweep, amplitude: 0.02, f0_hz: 0.5, f1_hz: 1.5, sweep_time: 20.0}
rig:
  name: paper-2dof-sim
  backend: sim
  sim:
    specimen: {m_a: 1.0, k_a: 100.0, c_a: 0.15, k_c: 235.0, c_c: 0.15}
    emulated: {m_b: 1.0, k_b: 100.0, c_b: 0.15}
    interface_actuator: {bandwidth: 20.0}
    excitation_actuator: {bandwidth: 20.0}
  limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0}
