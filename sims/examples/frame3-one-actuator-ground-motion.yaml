# A hybrid test beyond the paper's rig: a three-storey shear frame under ground acceleration,
# its first storey's specimen tested on a rig with one actuator (no excitation actuator).
#
# Numerical substructure: the frame (three 1 kg floors, 200 N/m storeys, light damping) in
# relative coordinates: M x'' + C x' + K x = -M ι ẍg + e_1 F, F the measured force from the
# specimen at floor1, ι all ones. No base input: the ground acts through ẍg alone, so the log
# has xg_ddot and no r1/r2.
# Physical substructure (simulated): spring/damper c from the interface actuator's rod to
# mass A, spring/damper a from mass A to the strong floor. The specimen sits on the strong
# floor, so the ground motion reaches it only through the frame (the actuator), as in a lab.
# The log: /rtht/cycle with x_num, x_meas, f_meas, u, xg_ddot, x2_meas and MCSMD's fields;
# /rtht/model with floor1, floor2, floor3; /rtht/sim with the rig's x1, x2, f (no emulated
# whole system: the paper's two-mass rig has only its own, driven by r1; an assembled rig
# (docs/physical.md, the specimen as `kind: linear`) builds one for any model).
test:
  name: frame3-one-actuator-ground-motion
  description: 3-storey frame, floor-1 specimen on one actuator, ground acceleration
  duration: 60.0
  substructure:
    kind: mck
    dofs: [floor1, floor2, floor3]
    interface: floor1
    m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    c: [[0.8, -0.4, 0.0], [-0.4, 0.8, -0.4], [0.0, -0.4, 0.4]]
    k: [[400.0, -200.0, 0.0], [-200.0, 400.0, -200.0], [0.0, -200.0, 200.0]]
  controller: {kind: mcsmd, a_m: 40.0, b_m: 40.0, alpha: 5.0, beta: 0.5, c_e: 400.0, k0: 0.0, kr0: 0.0}
  excitation:
    ground_acceleration: {kind: ramped_sine, amplitude: 0.3, frequency_hz: 0.6, ramp: 5.0}
rig:
  name: one-actuator-sim
  backend: sim
  sim:
    specimen: {m_a: 1.0, k_a: 100.0, c_a: 0.15, k_c: 235.0, c_c: 0.15}
    emulated: null
    interface_actuator: {bandwidth: 20.0}
    excitation_actuator: null
  limits: {stroke: 0.1, velocity: 1.0, force: 200.0, gain_bound: 50.0}
