# Any scenario on the CAN backend over python-can's virtual bus, with the CAN rig emulator
# (sims/can_emulator.py) playing the scenario's simulated rig in the same process, stepped once
# per cycle after each write (backend can-emulated: the can backend plus the emulator beside
# it): `rtht sim SCENARIO.yaml --rig deploy/rig-can-virtual.yaml`. The scenario's rig.sim
# section is what the emulator plays; everything else about the rig comes from here.
name: can-virtual
backend: can-emulated
can:
  interface: virtual
  channel: rtht-can-virtual
  bitrate: 1000000
  dbc: can/rtht-rig.dbc
  sensors:
    # A stuck interface transducer trips (health FROZEN) once its value repeats for 2 s. At
    # rest it repeats too: the zero-gain scenarios hold still for up to 0.63 s before the
    # adaptation moves them, the daemon's holds last 0.1 s. tracking_error catches it sooner
    # once the model moves away.
    x1: {signal: IF_Feedback.Position, frozen_cycles: 2000}
    x_r2: {signal: EX_Feedback.Position}
    # A stuck load cell repeats its last frame's value. The emulated cell may be noise-free,
    # and then repeats too whenever the rig rests (the zero-gain scenarios for seconds), so
    # a repeat counts only while the interface rod moves: FROZEN after 200 cycles unchanged
    # during which x1 travelled 1 mm (0.24 N, 235 LSB, on the paper's 235 N/m specimen).
    f: {signal: LC_Force.Force, sign: -1, frozen_cycles: 200, frozen_motion: 0.001}
  commands:
    u: {signal: IF_Command.Position}
    u_r2: {signal: EX_Command.Position}
  emulator:                  # how the emulated devices behave (faults: docs/can.md)
    load_cell_sign: -1
limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0, stale_cycles: 5,
         tracking_error: 0.025}  # a sensor or actuator that stops following trips
log_dir: logs
