"""The debiased measurement of C_L^KK: data-tuned simulations, mean field, RDN0/MCN0,
N1, transfer, covariance, the simulation cache and the measurement file
(``docs/measurement.md``)."""
