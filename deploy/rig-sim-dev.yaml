# The simulated rig for development, without root or the unit: the rig of deploy/rig-sim.yaml
# (keep them the same: tests/test_cli_lab.py checks that only the paths differ), with the
# socket in /tmp and the logs in ./logs (relative to the directory rtht serve runs in):
#   rtht serve --config deploy/rig-sim-dev.yaml
#   rtht start sims/scenarios/fig12-mcsmd-case1-initial-gains-noise.yaml --socket /tmp/rtht.sock
# The daemon runs a test on this file's limits, not the scenario's: from zero gains
# (fig11, fig16) the adaptation burst trips the 0.1 m stroke near 24 s, as on a real rig.
# The sim section is the reference rig (sims/reference.py, docs/method.md).
name: dev-sim
backend: sim
sim:
  specimen: {m_a: 1.0, k_a: 100.0, c_a: 0.15, k_c: 235.0, c_c: 0.15}
  emulated: {m_b: 1.0, k_b: 100.0, c_b: 0.15}
  interface_actuator: {bandwidth: 20.0}
  excitation_actuator: {bandwidth: 20.0}
  faults: []
loop: {rate_hz: 1000.0, priority: 80, lateness_bound: 0.005, max_consecutive_misses: 10}
limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0, stale_cycles: 5,
         tracking_error: 0.025}
log_dir: logs
daemon:
  socket: /tmp/rtht.sock
  group: null
  ramp_in: 1.0
  ramp_out: 1.0
  fault_ramp: 0.5
  ramp_rate: 0.5
  hold_after: 0.1
  heartbeat_timeout: 0.5
