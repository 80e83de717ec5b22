# Paper Fig. 11: MCSMD, excitation Case 1 (r2 only), adaptive gains from zero.
# Expect good agreement near 30 s, a burst of the second mode while the gains adapt, then
# accurate tracking after about 60 s.
test:
  name: fig11-mcsmd-case1-zero-gains
  description: MCSMD Case 1 from zero gains, 0.5 Hz 0.02 m sine on r2 ramped over 20 s
  duration: 100.0
  substructure:          # numerical substructure: mass B and spring/damper b to r1
    kind: chain
    masses: [1.0]
    springs: [100.0]
    dampers: [0.15]
    dofs: [B]
    interface: B
  controller: {kind: mcsmd, a_m: 40.0, b_m: 40.0, alpha: 5.0, beta: 0.5, c_e: 400.0, k0: 0.0, kr0: 0.0}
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
  # Stroke 0.3 m, not the rig's 0.1 m: the paper's simulation shows the whole adaptation burst
  # (the command peaks near 0.22 m here, docs/method.md). On a real 0.1 m rig the burst would
  # trip the stroke interlock, which is why the paper recommends starting from initial gains
  # (the initial-gains scenario beside this one).
  limits: {stroke: 0.3, velocity: 5.0, force: 200.0, gain_bound: 50.0}
