# A passive MR damper as the first story's specimen of the RTHS benchmark's frame (case 1), on
# the servo-hydraulic actuator with control-structure interaction, under El Centro x 0.4.
#
# Numerical substructure: the whole 3-story frame (m = 1000 kg a floor, 5 % classical modal
# damping, the benchmark's K) less the specimen's moving mass at floor 1 (29.13 kg, the
# benchmark's m_e): M_n = M - diag(29.13, 0, 0), with the whole frame's ground load -M ι ẍg
# as ground_influence ι_n = M_n⁻¹ M 1. The damper is added to the frame's first story.
# Physical substructure (simulated): the moving mass and an MR damper, Spencer, Dyke, Sain
# and Carlson (1997)'s phenomenological model with their identified parameters, at a fixed
# 1.0 V (passive-on): about 1 kN at the velocities here, so the damper is a few per cent of
# the story's force. The actuator drives mass and damper, and the damper's own dynamics
# (CSI) now shape the transfer system: there is no k_e to hold the rod, the inner loop does.
# Controller: the fitted feedforward of rtht/control/blocks/design.py (the benchmark compensators'
# rule: a second-order inverse of the plant matched at DC and at the frame's first mode),
# computed from this rig's plant about rest, where the damper has not yielded: a 28.6 kN s/m
# dashpot (design.specimen_stiffness; tests/test_scenarios.py checks the numbers are the
# rule's). The benchmark's sample controller (phase lead + PI 2 + 95/s), designed for the
# linear specimen, is unstable here at rest: the damper's force through the frame's second
# mode moves the target with the rod, and the tracking loop has a gain margin of -5.3 dB at
# 18 Hz; it held a 23 Hz limit cycle (±0.25 mm, ±660 N) in every quiet stretch, bounded only
# by the damper's yield (docs/physical.md). The direct command is unstable on this rig as on
# the linear one (frame3-linear-csi-direct-elcentro.yaml).
# The emulated reference is assembled from the two: the frame with the damper at floor 1,
# integrated by RK4 beside the rig (4 steps a cycle; its z-equation's stiffness, about 1e4 1/s
# at these velocities, keeps RK4 stable at 61 µs).
test:
  name: frame3-mrdamper-elcentro
  description: RTHS benchmark frame case 1, passive MR damper at the first story on the CSI actuator, El Centro x0.4
  duration: 41.2
  substructure:
    kind: mck
    dofs: [floor1, floor2, floor3]
    interface: floor1
    m: [[970.87, 0.0, 0.0], [0.0, 1000.0, 0.0], [0.0, 0.0, 1000.0]]
    c: [[14084.2984348, -7873.20658567, 440.44801604], [-7873.20658567, 14943.65335598, -6348.82542679], [440.44801604, -6348.82542679, 7222.96174068]]
    k: [[26054883.8796, -23133938.8771, 5937035.4633], [-23133938.8771, 32560774.1864, -14419970.7772], [5937035.4633, -14419970.7772, 9267275.5062]]
    ground_influence: [1.03000401701, 1.0, 1.0]
  controller: {kind: feedforward, plant: {num: [1.0], den: [0.00021428075891131393, 0.01941693435755269, 0.9745714363179101]}}
  excitation:
    ground_acceleration: {kind: record, path: ../motions/elcentro_ns_chopra.csv, unit: g, scale: 0.4, pad_before: 5.0, pad_after: 5.0}
rig:
  name: rths-benchmark-mrdamper-sim
  backend: sim
  loop: {rate_hz: 4096.0}
  sim:
    specimen: {kind: mr_damper, voltage: 1.0, m: 29.13}
    interface_actuator: {kind: servo_hydraulic, force_limit: 8900.0}
    substeps: 4
    sensors:
      x1: {noise: gaussian, sigma: 1.6e-5, range: 3.8, quantum: 3.814697265625e-06, seed: 1}
      f: {noise: gaussian, sigma: 2.18, seed: 2}
  # velocity: the interlock checks the command rate, 1 m/s as on the benchmark's PI rigs (the
  # feedforward's command follows the model, far slower)
  limits: {stroke: 0.007, velocity: 1.0, force: 8900.0}
