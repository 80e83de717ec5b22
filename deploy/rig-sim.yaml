# The simulated rig under the systemd unit (deploy/rtht.service), for trying the installed
# service without hardware: install as the README says, but copy this file instead of
# rig-can.yaml: cp /opt/rtht/deploy/rig-sim.yaml /etc/rtht/rig.yaml. Its paths are the unit's:
# the socket in RuntimeDirectory=rtht (/run/rtht), the logs in StateDirectory=rtht
# (/var/lib/rtht), the socket group one of the unit's SupplementaryGroups
# (tests/test_cli_lab.py checks them against the unit). Without root or the unit, serve
# deploy/rig-sim-dev.yaml: the same rig with paths a user may write.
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
log_dir: /var/lib/rtht/logs      # StateDirectory=rtht
daemon:
  socket: /run/rtht/rtht.sock   # RuntimeDirectory=rtht
  group: rtht-operators         # SupplementaryGroups; members may command the rig
  ramp_in: 1.0
  ramp_out: 1.0
  fault_ramp: 0.5
  ramp_rate: 0.5
  hold_after: 0.1
  heartbeat_timeout: 0.5
