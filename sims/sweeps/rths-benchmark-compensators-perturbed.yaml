# rtht's compensators on the RTHS benchmark's perturbed plants: every compensator of
# sims/scenarios/benchmark/ (configured on the NOMINAL plant by rtht/control/blocks/design.py)
# on 10 random transfer systems in each of the four cases, 280 runs. The perturbation is
# rths-benchmark-perturbed.yaml's (the notes' four parameters, the reference unchanged). Draw d
# of scenario i is SeedSequence(2020, spawn_key=(i, d)): each compensator meets its own 10
# plants from the same distribution (docs/benchmark.md). Direct is left out: it is unstable on
# the nominal plant already.
#
#   rtht sweep sims/sweeps/rths-benchmark-compensators-perturbed.yaml --out comp --by-case
#
# About 7 minutes on 2 cores.
name: rths-benchmark-compensators-perturbed
description: every compensator on 10 perturbed plants in each of the RTHS benchmark's four cases
scenarios:
  case1-sample-controller: ../scenarios/benchmark/case1-sample-controller.yaml
  case1-pi-lead: ../scenarios/benchmark/case1-pi-lead.yaml
  case1-feedforward: ../scenarios/benchmark/case1-feedforward.yaml
  case1-feedforward-pi: ../scenarios/benchmark/case1-feedforward-pi.yaml
  case1-extrapolation-3: ../scenarios/benchmark/case1-extrapolation-3.yaml
  case1-ats-1: ../scenarios/benchmark/case1-ats-1.yaml
  case1-mcsmd: ../scenarios/benchmark/case1-mcsmd.yaml
  case2-sample-controller: ../scenarios/benchmark/case2-sample-controller.yaml
  case2-pi-lead: ../scenarios/benchmark/case2-pi-lead.yaml
  case2-feedforward: ../scenarios/benchmark/case2-feedforward.yaml
  case2-feedforward-pi: ../scenarios/benchmark/case2-feedforward-pi.yaml
  case2-extrapolation-3: ../scenarios/benchmark/case2-extrapolation-3.yaml
  case2-ats-1: ../scenarios/benchmark/case2-ats-1.yaml
  case2-mcsmd: ../scenarios/benchmark/case2-mcsmd.yaml
  case3-sample-controller: ../scenarios/benchmark/case3-sample-controller.yaml
  case3-pi-lead: ../scenarios/benchmark/case3-pi-lead.yaml
  case3-feedforward: ../scenarios/benchmark/case3-feedforward.yaml
  case3-feedforward-pi: ../scenarios/benchmark/case3-feedforward-pi.yaml
  case3-extrapolation-3: ../scenarios/benchmark/case3-extrapolation-3.yaml
  case3-ats-1: ../scenarios/benchmark/case3-ats-1.yaml
  case3-mcsmd: ../scenarios/benchmark/case3-mcsmd.yaml
  case4-sample-controller: ../scenarios/benchmark/case4-sample-controller.yaml
  case4-pi-lead: ../scenarios/benchmark/case4-pi-lead.yaml
  case4-feedforward: ../scenarios/benchmark/case4-feedforward.yaml
  case4-feedforward-pi: ../scenarios/benchmark/case4-feedforward-pi.yaml
  case4-extrapolation-3: ../scenarios/benchmark/case4-extrapolation-3.yaml
  case4-ats-1: ../scenarios/benchmark/case4-ats-1.yaml
  case4-mcsmd: ../scenarios/benchmark/case4-mcsmd.yaml
seed: 2020
runs: 10
parameters:
  beta1: {normal: [425.0, 3.3]}
  beta2: {normal: [9.9976e+4, 3.3e+3]}
  a3: {normal: [3.3, 1.3], min: 0.0}
  k_e: {normal: [1.19e+6, 5.0e+4]}
derived:
  c_e: 2 * 0.0097 * sqrt(k_e * 29.13)
set:
  rig.sim.interface_actuator.beta1: beta1
  rig.sim.interface_actuator.beta2: beta2
  rig.sim.interface_actuator.a3: a3
  rig.sim.specimen.k: k_e
  rig.sim.specimen.c: c_e
  test.substructure.k.0.0: base + 1.19e6 - k_e
  test.substructure.c.0.0: base + 2 * 0.0097 * sqrt(1.19e6 * 29.13) - c_e
