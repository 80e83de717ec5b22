# The CAN path on a virtual socketcan interface, emulator in its own process (lab PC or any
# Linux with the vcan module):
#   sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
#   rtht emulate-rig --config deploy/rig-can-vcan.yaml        # terminal 1: the "hardware"
#   rtht sim SCENARIO.yaml --rig deploy/rig-can-vcan.yaml     # terminal 2 (or rtht serve)
# rtht sim --rig keeps the scenario's sim section; emulate-rig plays this file's sim section.
name: can-vcan
backend: can
sim:
  specimen: {m_a: 1.0, k_a: 100.0, c_a: 0.15, k_c: 235.0, c_c: 0.15}
  emulated: {m_b: 1.0, k_b: 100.0, c_b: 0.15}
  interface_actuator: {bandwidth: 20.0}
  excitation_actuator: {bandwidth: 20.0}
can:
  interface: socketcan
  channel: vcan0
  bitrate: 1000000
  dbc: can/rtht-rig.dbc
  sensors:
    x1: {signal: IF_Feedback.Position}
    x_r2: {signal: EX_Feedback.Position}
    f: {signal: LC_Force.Force, sign: -1}
  commands:
    u: {signal: IF_Command.Position}
    u_r2: {signal: EX_Command.Position}
  emulator:                  # what rtht emulate-rig plays (backend can never runs one)
    load_cell_sign: -1
limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0, stale_cycles: 5}
log_dir: logs
