# act_dr6_like_one_leg_nulled: one leg tSZ+CIB-deprojected (foreground-unbiased, docs/measurement.md); the template uses the MV filter (the nulled leg's C^tot changes the K response to kSZ only through the normalisation, which is unit by construction).
# The measurement comes from
#   ksztri measure --maps ILC --out meas --config likelihoods/measure_act_dr6_like_one_leg_nulled.yaml
# and is given at run time:
#   ksztri sample --likelihood act_dr6_like_one_leg_nulled --measurement meas/measurement.json --out chains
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
