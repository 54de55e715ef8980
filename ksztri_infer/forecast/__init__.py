"""Fisher forecasts of A_kSZ, z_mid and Δz for an experiment: noise through the ILC,
contaminants, the Gaussian covariance and the Fisher matrix (``docs/forecast.md``)."""
