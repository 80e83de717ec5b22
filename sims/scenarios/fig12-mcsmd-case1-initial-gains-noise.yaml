# Paper Fig. 12: MCSMD Case 1 from K(0) = -1.2, K_r(0) = 2.2 (Erzberger gains from a settling
# time 10 % off), with 5 % sensor noise on displacement and force. Expect tracking from the start.
test:
  name: fig12-mcsmd-case1-initial-gains-noise
  description: MCSMD Case 1 with initial gains and 5 % noise
  duration: 60.0
  substructure:          # numerical substructure: mass B and spring/damper b to r1
    kind: chain
    masses: [1.0]
    springs: [100.0]
    dampers: [0.15]
    dofs: [B]
    interface: B
  controller: {kind: mcsmd, a_m: 40.0, b_m: 40.0, alpha: 5.0, beta: 0.5, c_e: 400.0, k0: -1.2, kr0: 2.2}
  excitation:
    r1: {kind: none}
    r2: {kind: ramped_sine, amplitude: 0.02, frequency_hz: 0.5, ramp: 20.0}
rig:
  name: paper-2dof-sim
  backend: sim
  sim:
    specimen: {m_a: 1.0, k_a: 100.0, c_a: 0.15, k_c: 235.0, c_c: 0.15}
    emulated: {m_b: 1.0, k_b: 100.0, c_b: 0.15}
    interface_actuator: {bandwidth: 20.0}
    excitation_actuator: {bandwidth: 20.0}
    noise: {displacement: 0.00046, force: 0.041, seed: 12}
  limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0}
