# The RTHS benchmark's rig (Silva et al. 2020; ../shared/benchmarks/rths-benchmark.md), case 1,
# driven by the direct (uncompensated) command: the tracking delay the compensators remove.
#
# Numerical substructure: the 3-story frame (m = 1000 kg a floor, 5 % classical modal damping:
# 3.612, 15.997, 38.086 Hz) less the first story's specimen at floor 1 (m_e 29.13 kg,
# c_e 114.22 N s/m, k_e 1.19e6 N/m): M_n = M - diag(m_e, 0, 0), C_n = C - diag(c_e, 0, 0),
# K_n = K - diag(k_e, 0, 0). The benchmark loads it with the whole frame's -M ι ẍg, which is
# ground_influence ι_n = M_n⁻¹ M 1 = [1000/970.87, 1, 1] on the numerical model's own M_n.
# Physical substructure (simulated): the linear first story on the servo-hydraulic actuator
# with control-structure interaction (the benchmark's nominal plant: fifth order, DC gain
# 1.0075, about 25 ms of phase delay at 1 Hz and 23 ms near the first mode), the benchmark's
# sensor noise and A/D (σ 1.6e-5 m and 2.18 N, quantum 2^-18, saturation ±3.8).
# The emulated reference is assembled from the two: the whole frame, exactly.
#
# What it shows: the transfer system's delay (about 23 ms at 3.6 Hz) exceeds this case's
# critical delay (14.6 ms, the delay at which the substructured frame with an ideal actuator
# goes unstable), so the uncompensated test is unstable: its oscillation grows from the first
# strong cycles of the record, and the stroke interlock (the benchmark's ±7 mm) stops it, a few
# seconds into the motion. The benchmark's sample controller (pi_lead) runs the same rig
# stably; the compensators and the benchmark issues compare the rest.
test:
  name: frame3-linear-csi-direct-elcentro
  description: RTHS benchmark case 1, linear first story on the CSI actuator, direct command, El Centro x0.4
  duration: 41.2
  substructure:
    kind: mck
    dofs: [floor1, floor2, floor3]
    interface: floor1
    m: [[970.87, 0.0, 0.0], [0.0, 1000.0, 0.0], [0.0, 0.0, 1000.0]]
    c: [[13970.07757, -7873.206586, 440.448016], [-7873.206586, 14943.65336, -6348.825427], [440.448016, -6348.825427, 7222.961741]]
    k: [[24864883.8796, -23133938.8771, 5937035.4633], [-23133938.8771, 32560774.1864, -14419970.7772], [5937035.4633, -14419970.7772, 9267275.5062]]
    ground_influence: [1.03000401701, 1.0, 1.0]
  controller: {kind: direct}
  excitation:
    ground_acceleration: {kind: record, path: ../motions/elcentro_ns_chopra.csv, unit: g, scale: 0.4, pad_before: 5.0, pad_after: 5.0}
rig:
  name: rths-benchmark-sim
  backend: sim
  loop: {rate_hz: 4096.0}
  sim:
    specimen: {kind: linear, m: 29.13, c: 114.22, k: 1.19e6}
    interface_actuator: {kind: servo_hydraulic}   # the benchmark's nominal values
    sensors:
      x1: {noise: gaussian, sigma: 1.6e-5, range: 3.8, quantum: 3.814697265625e-06, seed: 1}
      f: {noise: gaussian, sigma: 2.18, seed: 2}
  limits: {stroke: 0.007, velocity: 0.3, force: 8900.0}
