# The RTHS benchmark's perturbed plants (Silva et al. 2020; ../shared/benchmarks/rths-benchmark.md):
# the sample controller on 20 random transfer systems in each of the four cases, 80 runs.
#
#   rtht sweep sims/sweeps/rths-benchmark-perturbed.yaml --out perturbed --by-case
#
# The notes' four perturbed parameters: the servo-valve's β1 and β2, the actuator's a3, and the
# specimen's stiffness k_e. The specimen's damping follows k_e at the fixed ζ_e = 0.0097
# (c_e = 2 ζ_e √(k_e m_e), m_e = 29.13 kg), and the numerical substructure is re-partitioned so
# that the reference frame (numerical + physical) is the case's own, unchanged:
# K_n[0][0] = K[0][0] - k_e and C_n[0][0] = C[0][0] - c_e, where K[0][0] and C[0][0] are the case
# file's K_n[0][0] and C_n[0][0] (its `base`) plus its nominal k_e and c_e.
#
# a3 ~ N(3.3, 1.3) puts about 0.56 % of its mass below 0, which the actuator model refuses
# (a3 >= 0: F' = Q - a2 ẋ - a3 F); a draw below 0 is redrawn (`min: 0.0`, a truncated normal).
#
# Reproducible by seed: draw d of case i is SeedSequence(2020, spawn_key=(i, d)), whatever the
# worker count. About 2 minutes on 2 cores (3 s a run).
name: rths-benchmark-perturbed
description: RTHS benchmark, sample controller, 20 perturbed plants in each of the four cases, El Centro x0.4
scenarios:
  case1: ../scenarios/rths-benchmark-case1.yaml
  case2: ../scenarios/rths-benchmark-case2.yaml
  case3: ../scenarios/rths-benchmark-case3.yaml
  case4: ../scenarios/rths-benchmark-case4.yaml
seed: 2020
runs: 20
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
