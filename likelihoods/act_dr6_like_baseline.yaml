# act_dr6_like_baseline: the paper's baseline: MV ILC in all four legs, cross-split, ℓ 3000–4000, 8 linear bins over 5 ≤ L ≤ 300.
# The measurement comes from
#   ksztri measure --maps ILC --out meas --config likelihoods/measure_act_dr6_like_baseline.yaml
# and is given at run time:
#   ksztri sample --likelihood act_dr6_like_baseline --measurement meas/measurement.json --out chains
# A_kSZ is the amplitude of the reionization template at the fiducial history (z_mid = 10,
# Δz_90 = 2.8, i.e. z_10 − z_90 = 2.1); the measurement is an upper limit where foregrounds remain.
measurement: measurement.json
covariance: {correction: hartlap}
components:
  - name: ksz
    template: {grid: ../templates/ksz_grid_measure_bins.npz}
    amplitude: A_kSZ
params:
  A_kSZ: {uniform: [0.0, 20000.0]}
  z_mid: {fixed: 10.0}
  dz: {fixed: 2.8}
sampler: {walkers: 24, max_steps: 10000, seed: 1}
