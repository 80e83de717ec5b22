# A yielding specimen under a recorded earthquake: an SDOF numerical substructure with a
# Bouc-Wen hysteretic specimen, MCSMD on the paper's first-order actuator, El Centro NS.
#
# Numerical substructure: 1 kg, 20 N/m, 0.1 N s/m (no base; the ground acts as -m ẍg).
# Physical substructure (simulated): a Bouc-Wen spring with viscous damping on the interface
# actuator's rod, anchored to the strong floor: k 20 N/m, alpha 0.1 (post-yield stiffness
# 2 N/m), A 1, beta = gamma = 25 1/m, n 1: z is bounded by A/(beta + gamma) = 20 mm, so the
# hysteretic part yields at about 0.4 N, c 0.05 N s/m. Together: 40 N/m elastic on 1 kg, 1.0 Hz
# before yield, 0.73 Hz after.
# Transfer system: the paper's 20/(s + 20) lag (a 50 ms time constant, far more delay than the
# 1 Hz structure tolerates uncompensated), compensated by MCSMD starting as the direct
# command (K_r(0) = 1, K(0) = 0). From zero gains the actuator stands still until the gains
# adapt, and the yielding specimen keeps the offset the early mistracking left (fidelity NRMS
# 130 %, against 60 % from K_r(0) = 1).
# Excitation: El Centro 1940 NS (sims/motions/PROVENANCE.md) x 0.3, 2 s of zeros before.
# The emulated reference is assembled from the two: the same SDOF with the same Bouc-Wen
# spring, integrated by RK4 beside the rig (10 steps a cycle).
test:
  name: sdof-boucwen-elcentro
  description: SDOF with a Bouc-Wen specimen, MCSMD on a first-order actuator, El Centro x0.3
  duration: 36.0
  substructure:
    kind: mck
    dofs: [x]
    m: [[1.0]]
    c: [[0.1]]
    k: [[20.0]]
  controller: {kind: mcsmd, a_m: 40.0, b_m: 40.0, alpha: 5.0, beta: 0.5, c_e: 400.0, k0: 0.0, kr0: 1.0}
  excitation:
    ground_acceleration: {kind: record, path: ../motions/elcentro_ns_chopra.csv, unit: g, scale: 0.3, pad_before: 2.0, pad_after: 2.0}
rig:
  name: boucwen-sim
  backend: sim
  sim:
    specimen: {kind: bouc_wen, k: 20.0, alpha: 0.1, A: 1.0, beta: 25.0, gamma: 25.0, n: 1.0, c: 0.05}
    interface_actuator: {kind: first_order, bandwidth: 20.0}
    substeps: 10
    sensors:
      x1: {noise: uniform, peak: 1.0e-5, seed: 1}
      f: {noise: uniform, peak: 1.0e-3, seed: 2}
  limits: {stroke: 0.1, velocity: 1.0, force: 50.0}
