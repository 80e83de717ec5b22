# Paper Figs. 13-14: substructuring MCS, excitation Case 2 (r1 only).
# Expect a slight phase lag and a slowly growing second mode (about 3.8 Hz).
test:
  name: fig13-mcs-case2
  description: Substructuring MCS Case 2, 0.5 Hz 0.02 m sine on r1 ramped over 20 s
  duration: 100.0
  substructure:          # numerical substructure: mass B and spring/damper b to r1
    kind: chain
    masses: [1.0]
    springs: [100.0]
    dampers: [0.15]
    dofs: [B]
    interface: B
  controller: {kind: mcs, alpha: 5.0, beta: 0.5, c_e: 400.0, k0: 0.0, kr0: 0.0}
  excitation:
    r1: {kind: ramped_sine, amplitude: 0.02, frequency_hz: 0.5, ramp: 20.0}
    r2: {kind: none}
rig:
  name: paper-2dof-sim
  backend: sim
  sim:
    specimen: {m_a: 1.0, k_a: 100.0, c_a: 0.15, k_c: 235.0, c_c: 0.15}
    emulated: {m_b: 1.0, k_b: 100.0, c_b: 0.15}
    interface_actuator: {bandwidth: 20.0}
    excitation_actuator: {bandwidth: 20.0}
  limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0}
